"""Stable neo-Hookean corner forces on SIMD lanes: W tets per loop item (16 in f32, 8 in f64).

Smith, de Goes, Kim 2018, "Stable Neo-Hookean Flesh Simulation", with the Lame remap of
:class:`fem.materials.StableNeoHookean`: P = mu' (1 - 1 / (I_C + 1)) F + lam' (J - alpha) cof(F), F = Ds B,
corner forces G = -V0' P B^T (columns -> corners 1..3, corner 0 gets minus their sum), the same as
:func:`fem.force_kernels.elastic_tet_forces_invariant` for kind 2, rounded differently.

Every step is a product or sum of "lane values" (``ti.Vector`` of W entries standing for W tets), compiled
with ``real_matrix_scalarize`` off (:func:`fem.svd_kernels.vector_lanes`) into one LLVM vector each. Taichi 1.7.4
cannot read or write Vector or Matrix fields in such a kernel (a component read returns garbage), so the
kernel works on flat ndarrays in the AoS layout of the arena's fields, loaded and stored per lane; over
ndarrays it also compiles once per precision rather than once per Model.

Data (docs/decisions.md, "Stable neo-Hookean corner forces on SIMD lanes"), ``padded`` = tet_count rounded
up to W:

- on the Model (:class:`ModelLanes`): ``tets`` (padded * 4,) int32 vertex indices; ``parameters``
  (padded * 3,) (mu' [Pa], lam' [Pa], alpha) of the lane tets, zero elsewhere, so every other tet and the
  padding compute finite zeros; ``x`` (vertex_count * 3,) [m] positions packed per pass; ``force``
  (padded * 12,) [N] corner forces, tet-major, corner-major, xyz (the layout of a (tet_count, 4) 3-vector field);
- on the Control (:class:`ControlLanes`): ``shape`` (padded * 9,) B = Dm^-1 Fp^-1 row-major [1/m] and ``volume``
  (padded,) V0' [m^3], copied from the Control's fields whenever the rest stretch is set.
"""

import numpy as np
import taichi as ti

from . import backend
from . import svd_kernels as sv
from . import transfer_kernels as tk
from .material_kernels import KIND_STABLE_NEO_HOOKEAN


@ti.func
def snh_corner_forces(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22,
                      volume, mu, lam, alpha):
    """The 12 corner-force components (corner 0 xyz, ..., corner 3 xyz) [N] of tets with edge matrix
    Ds = [[d00, d01, d02], ...] [m], B = [[b00, ...]] [1/m], V0' ``volume`` [m^3] and parameters mu', lam' [Pa],
    alpha; each argument a lane value."""
    f00 = d00 * b00 + d01 * b10 + d02 * b20
    f01 = d00 * b01 + d01 * b11 + d02 * b21
    f02 = d00 * b02 + d01 * b12 + d02 * b22
    f10 = d10 * b00 + d11 * b10 + d12 * b20
    f11 = d10 * b01 + d11 * b11 + d12 * b21
    f12 = d10 * b02 + d11 * b12 + d12 * b22
    f20 = d20 * b00 + d21 * b10 + d22 * b20
    f21 = d20 * b01 + d21 * b11 + d22 * b21
    f22 = d20 * b02 + d21 * b12 + d22 * b22
    ic = (f00 * f00 + f01 * f01 + f02 * f02 + f10 * f10 + f11 * f11 + f12 * f12 + f20 * f20 + f21 * f21
          + f22 * f22)
    # cof(F): column j is f_k x f_l of F's columns (j, k, l cyclic)
    c00 = f11 * f22 - f21 * f12
    c10 = f21 * f02 - f01 * f22
    c20 = f01 * f12 - f11 * f02
    c01 = f12 * f20 - f22 * f10
    c11 = f22 * f00 - f02 * f20
    c21 = f02 * f10 - f12 * f00
    c02 = f10 * f21 - f20 * f11
    c12 = f20 * f01 - f00 * f21
    c22 = f00 * f11 - f10 * f01
    J = f00 * c00 + f10 * c10 + f20 * c20
    a = mu * (1.0 - 1.0 / (ic + 1.0))
    b = lam * (J - alpha)
    s = 0.0 - volume  # no unary minus on lanes (Taichi 1.7.4)
    p00 = s * (a * f00 + b * c00)
    p01 = s * (a * f01 + b * c01)
    p02 = s * (a * f02 + b * c02)
    p10 = s * (a * f10 + b * c10)
    p11 = s * (a * f11 + b * c11)
    p12 = s * (a * f12 + b * c12)
    p20 = s * (a * f20 + b * c20)
    p21 = s * (a * f21 + b * c21)
    p22 = s * (a * f22 + b * c22)
    # G = -V0' P B^T, G_ij = sum_k P_ik B_jk; corner j + 1 gets column j
    g00 = p00 * b00 + p01 * b01 + p02 * b02
    g10 = p10 * b00 + p11 * b01 + p12 * b02
    g20 = p20 * b00 + p21 * b01 + p22 * b02
    g01 = p00 * b10 + p01 * b11 + p02 * b12
    g11 = p10 * b10 + p11 * b11 + p12 * b12
    g21 = p20 * b10 + p21 * b11 + p22 * b12
    g02 = p00 * b20 + p01 * b21 + p02 * b22
    g12 = p10 * b20 + p11 * b21 + p12 * b22
    g22 = p20 * b20 + p21 * b21 + p22 * b22
    return (0.0 - (g00 + g01 + g02), 0.0 - (g10 + g11 + g12), 0.0 - (g20 + g21 + g22),
            g00, g10, g20, g01, g11, g21, g02, g12, g22)


@ti.kernel
def snh_forces_lanes(x: ti.types.ndarray(ndim=1), tets: ti.types.ndarray(ndim=1),
                     shape: ti.types.ndarray(ndim=1), volume: ti.types.ndarray(ndim=1),
                     parameters: ti.types.ndarray(ndim=1), force: ti.types.ndarray(ndim=1),
                     width: ti.template()):
    """Corner forces of every padded tet into ``force`` (layouts in the module docstring), ``width`` tets per
    loop item; compile it with ``real_matrix_scalarize`` off (:func:`corner_forces`). Always parallel, in every
    arena, like the lane SVD (whose serialized loop compiled to code that rounded differently)."""
    for block in range(volume.shape[0] // width):
        base = block * width
        idx = [[tets[(base + l) * 4 + k] for l in ti.static(range(width))] for k in ti.static(range(4))]
        # d[i][k] = Ds_ik = x_{k+1, i} - x_{0, i}
        d = [[ti.Vector([x[idx[k + 1][l] * 3 + i] - x[idx[0][l] * 3 + i] for l in ti.static(range(width))])
              for k in ti.static(range(3))] for i in ti.static(range(3))]
        B = [ti.Vector([shape[(base + l) * 9 + r] for l in ti.static(range(width))]) for r in ti.static(range(9))]
        p = [ti.Vector([parameters[(base + l) * 3 + r] for l in ti.static(range(width))])
             for r in ti.static(range(3))]
        v = ti.Vector([volume[base + l] for l in ti.static(range(width))])
        out = snh_corner_forces(d[0][0], d[0][1], d[0][2], d[1][0], d[1][1], d[1][2], d[2][0], d[2][1], d[2][2],
                                B[0], B[1], B[2], B[3], B[4], B[5], B[6], B[7], B[8], v, p[0], p[1], p[2])
        for l in ti.static(range(width)):
            for r in ti.static(range(12)):
                force[(base + l) * 12 + r] = out[r][l]


@ti.kernel
def copy_constants(model: ti.template(), control: ti.template(), shape: ti.types.ndarray(ndim=1),
                   volume: ti.types.ndarray(ndim=1)):
    """The Control's B and V0' (fields) into the flat lane arrays ``shape``, ``volume``."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        B = control.tet_shape[t]
        for i, j in ti.static(ti.ndrange(3, 3)):
            shape[t * 9 + 3 * i + j] = B[i, j]
        volume[t] = control.tet_volume[t]


def host_lane_tets(kind: np.ndarray, needs_svd: np.ndarray) -> np.ndarray:
    """Which tets take the lanes, (tet_count,) bool: stable neo-Hookean (kind 2) tets that need no SVD, on a
    backend that runs lanes (the CPU's ``svd="lanes"``)."""
    if backend.config().svd != "lanes":
        return np.zeros(len(kind), bool)
    return (kind == KIND_STABLE_NEO_HOOKEAN) & ~needs_svd


class ModelLanes:
    """A Model's static lane arrays and per-pass buffers (module docstring), for a Model with lane tets."""

    def __init__(self, host_tets: np.ndarray, host_parameters: np.ndarray, lane_tets: np.ndarray,
                 vertex_count: int):
        tet_count = len(host_tets)
        self.width = sv.lane_width(backend.config().precision)
        self.padded = -(-tet_count // self.width) * self.width
        tets = np.zeros((self.padded, 4), np.int32)
        tets[:tet_count] = host_tets
        parameters = np.zeros((self.padded, 3))
        parameters[:tet_count][lane_tets] = host_parameters[lane_tets, :3]
        self.tets = ti.ndarray(ti.i32, self.padded * 4)
        self.tets.from_numpy(tets.ravel())
        self.parameters = ti.ndarray(backend.real, self.padded * 3)
        self.parameters.from_numpy(backend.to_real(parameters.ravel()))
        self.x = ti.ndarray(backend.real, vertex_count * 3)
        self.force = ti.ndarray(backend.real, self.padded * 12)
        self.force.fill(0.0)

    def host_forces(self, tet_count: int) -> np.ndarray:
        """The last pass's corner forces [N], shape (tet_count, 4, 3), float64."""
        return self.force.to_numpy().astype(np.float64)[:tet_count * 12].reshape(tet_count, 4, 3)


class ControlLanes:
    """A Control's copies of B and V0' for the lanes (module docstring)."""

    def __init__(self, lanes: ModelLanes):
        self.shape = ti.ndarray(backend.real, lanes.padded * 9)
        self.volume = ti.ndarray(backend.real, lanes.padded)
        self.shape.fill(0.0)
        self.volume.fill(0.0)

    def update(self, model, control) -> None:
        """Copy the Control's B and V0' (just derived from its rest stretch)."""
        copy_constants(model, control, self.shape, self.volume)


def corner_forces(model, control, x) -> None:
    """Corner forces [N] of the lane tets of ``model`` at positions ``x`` (a 3-vector field) into
    ``model.lanes.force``."""
    lanes = model.lanes
    tk.pack_vectors(x, lanes.x, model.serial_vertices)
    with sv.vector_lanes():
        snh_forces_lanes(lanes.x, lanes.tets, control.lanes.shape, control.lanes.volume, lanes.parameters,
                         lanes.force, lanes.width)
