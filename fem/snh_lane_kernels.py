"""Stable neo-Hookean corner forces on SIMD lanes: W tets per loop item (one SIMD register of them).

Smith, de Goes, Kim 2018, "Stable Neo-Hookean Flesh Simulation", with the Lame remap of
:class:`fem.materials.StableNeoHookean`: P = mu' (1 - 1 / (I_C + 1)) F + lam' (J - alpha) cof(F), F = Ds B,
corner forces G = -V0' P B^T (V0' folded into mu' and lam') (columns -> corners 1..3, corner 0 gets minus their sum), the same as
:func:`fem.force_kernels.elastic_tet_forces_invariant` for kind 2, rounded differently.

Every step is a product or sum of lane values (:mod:`fem.lane_funcs`). Taichi 1.7.4 cannot read or write
Vector or Matrix fields in such a kernel (a component read returns garbage), so the kernel works on the flat
ndarrays of :mod:`fem.lanes` (layouts there), loaded and stored per lane; over ndarrays it also compiles once
per precision rather than once per Model.
"""

import taichi as ti

from . import launch
from .lane_funcs import deformation_gradient, load_block, store_block, stress_corner_forces


@ti.func
def snh_corner_forces(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22,
                      mu, lam, alpha):
    """The 12 corner-force components (corner 0 xyz, ..., corner 3 xyz) [N] of tets with edge matrix
    Ds = [[d00, d01, d02], ...] [m], B = [[b00, ...]] [1/m] and parameters V0' mu', V0' lam' [Pa m^3] (the rest
    volume folded in), alpha; each argument a lane value."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = deformation_gradient(
        d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22)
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
    return stress_corner_forces(a * f00 + b * c00, a * f01 + b * c01, a * f02 + b * c02, a * f10 + b * c10,
                                a * f11 + b * c11, a * f12 + b * c12, a * f20 + b * c20, a * f21 + b * c21,
                                a * f22 + b * c22, b00, b01, b02, b10, b11, b12, b20, b21, b22)


@launch.kernel
def snh_forces_lanes(x: ti.types.ndarray(ndim=1), tets: ti.types.ndarray(ndim=1),
                     shape: ti.types.ndarray(ndim=1), parameters: ti.types.ndarray(ndim=1), force: ti.types.ndarray(ndim=1), first_block: ti.i32,
                     block_count: ti.i32, width: ti.template()):
    """Corner forces of the slots of blocks ``first_block`` .. + ``block_count`` into ``force`` (layouts in
    :mod:`fem.lanes`), ``width`` slots per loop item; compile it with ``real_matrix_scalarize`` off
    (:func:`fem.lanes.corner_forces`). Always parallel, in every arena, like the lane SVD (whose serialized
    loop compiled to code that rounded differently)."""
    for block in range(block_count):
        base = (first_block + block) * width
        (d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22, mu, lam, alpha,
         _) = load_block(x, tets, shape, parameters, base, width)
        out = snh_corner_forces(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21,
                                b22, mu, lam, alpha)
        store_block(force, base, out, width)
