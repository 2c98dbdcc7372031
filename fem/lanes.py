"""Which tets take the SIMD-lane force kernels, and the flat arrays those kernels read and write.

Two lane kernels compute elastic corner forces, W tets per loop item (one SIMD register of them,
:func:`fem.svd_kernels.lane_width`), on the CPU's ``svd="lanes"`` backend:

- :mod:`fem.snh_lane_kernels`: stable neo-Hookean (kind 2) tets that need no SVD;
- :mod:`fem.corotated_lane_kernels`: corotated and spline-hardening corotated (kinds 0, 1) tets without
  diagonal damping (which keeps U and V per tet for the damping passes, so it stays on the scratch passes of
  :mod:`fem.force_kernels`).

Each kernel runs over whole blocks of its own tets, so the arrays are in *slot* order (docs/decisions.md,
"lane slots"): the stable neo-Hookean lane tets in tet order, padded to a whole block, then the corotated
ones, padded likewise; ``padded`` slots in all. Lanes do not interact, so a tet's bits do not depend on its
slot or on what shares the arena.

Data, all flat ``ti.ndarray``s. The per-slot arrays with several rows are *blocked* (docs/decisions.md, "lane
blocks"): the W slots of a block sit together, row by row, so slot s's row r is at
``(s // W) * rows * W + r * W + s % W`` and a lane kernel loads each row of
a block as one whole vector (measured, with the forces then stored blocked too: the stable neo-Hookean pass
8.1 -> 6.7 ms at 1M tets, the same bits).

- on the Model (:class:`ModelLanes`): ``tet_slot`` (tet_count,) int32 the slot of each tet, -1 for tets
  without one;
  ``tets`` (padded * 4,) int32 vertex indices, slot-major (each lane's four are read as scalars);
  ``parameters`` (padded * 4,), blocked: (mu' [Pa], lam' [Pa], alpha, 0) for stable neo-Hookean slots,
  (mu [Pa], lam [Pa], h, c) for corotated ones, with the hardening strain h and c = (k - 1) / (3 h^2) of the
  spline (kind 0 as h = 1, c = 0), and (0, 0, 1, 0) for padding, so padding computes finite zeros; ``x``
  (vertex_count * 3,) [m] positions packed per pass; ``force`` (padded * 9,) [N] the corner forces of
  corners 1-3, *not* blocked but slot-major, corner-major, xyz (slot s's corner c's component d at
  9 s + 3 (c - 1) + d): the gather of each vertex's corners then reads a corner's three components from one
  cache line, not three (measured: the gather 4.0-4.2 -> 3.2-3.3 ms at 1M tets, the lane pass's stores no
  slower, the same bits). Corner 0's force is minus the sum of the other three, so it is not stored: the
  gather forms it from the slot's 9 values with the lane kernels' own operations, 0 - (f1 + f2 + f3) per
  component, hence the same bits, and a quarter fewer bytes are written and read back
  (docs/decisions.md, "corner 0 formed in the gather");
- on the Control (:class:`ControlLanes`): ``shape`` (padded * 9,) B = Dm^-1 Fp^-1, blocked, rows row-major
  [1/m], and ``parameters`` (padded * 4,), blocked: the Model's with the first two times V0' (V0' mu' [Pa m^3],
  ...; the kernels' stresses are linear in them, so V0' need not be read and multiplied apart: measured 6.69
  -> 6.43 ms for the stable neo-Hookean pass at 1M tets), written with the Control's fields whenever the rest
  stretch is set (:func:`fem.force_kernels.tet_constants`).
"""

import numpy as np
import taichi as ti

from . import backend
from . import corotated_lane_kernels as ck
from . import snh_lane_kernels as sk
from . import svd_kernels as sv
from . import transfer_kernels as tk
from .material_kernels import KIND_COROTATED, KIND_HARDENING, KIND_STABLE_NEO_HOOKEAN


def host_lane_paths(kind: np.ndarray, needs_svd: np.ndarray, diagonal_damping: np.ndarray):
    """(snh, corotated): per tet (tet_count,) bool, whether it takes the stable neo-Hookean or the corotated
    lane kernel; both all False off the ``svd="lanes"`` backend. ``diagonal_damping``: tets whose damping works
    in the SVD frame."""
    if backend.config().svd != "lanes":
        none = np.zeros(len(kind), bool)
        return none, none.copy()
    snh = (kind == KIND_STABLE_NEO_HOOKEAN) & ~needs_svd
    corotated = np.isin(kind, (KIND_COROTATED, KIND_HARDENING)) & ~diagonal_damping
    return snh, corotated


def to_blocked(values: np.ndarray, width: int) -> np.ndarray:
    """(padded, rows) per-slot values, padded a multiple of ``width``, as the flat blocked array (padded * rows,)."""
    padded, rows = values.shape
    return values.reshape(padded // width, width, rows).transpose(0, 2, 1).ravel()


class ModelLanes:
    """A Model's static lane arrays and per-pass buffers (module docstring), for a Model with lane tets.

    host_tets (tet_count, 4), host_parameters (tet_count, 4) the kernel parameters, host_kind (tet_count,),
    snh and corotated the masks of :func:`host_lane_paths`.
    """

    def __init__(self, host_tets: np.ndarray, host_parameters: np.ndarray, host_kind: np.ndarray,
                 snh: np.ndarray, corotated: np.ndarray, vertex_count: int):
        self.width = sv.lane_width(backend.config().precision)
        snh_tets, corotated_tets = np.flatnonzero(snh), np.flatnonzero(corotated)
        #: (first block, block count) of each kernel's slots.
        self.snh_blocks = (0, -(-len(snh_tets) // self.width))
        self.corotated_blocks = (self.snh_blocks[1], -(-len(corotated_tets) // self.width))
        self.padded = (self.snh_blocks[1] + self.corotated_blocks[1]) * self.width
        slot_tet = np.full(self.padded, -1, np.int64)
        slot_tet[:len(snh_tets)] = snh_tets
        start = self.corotated_blocks[0] * self.width
        slot_tet[start:start + len(corotated_tets)] = corotated_tets
        #: Per tet: its slot, -1 for tets that take no lanes (tet_count,) int64.
        self.host_tet_slot = np.full(len(host_tets), -1, np.int64)
        self.host_tet_slot[slot_tet[slot_tet >= 0]] = np.flatnonzero(slot_tet >= 0)
        self.host_slot_tet = slot_tet
        valid = slot_tet >= 0
        tets = np.zeros((self.padded, 4), np.int32)
        tets[valid] = host_tets[slot_tet[valid]]
        parameters = np.tile([0.0, 0.0, 1.0, 0.0], (self.padded, 1))
        snh_slots = slice(0, len(snh_tets))
        parameters[snh_slots, :3] = host_parameters[snh_tets, :3]
        parameters[snh_slots, 3] = 0.0
        rows = slice(start, start + len(corotated_tets))
        parameters[rows, :2] = host_parameters[corotated_tets, :2]
        # (h, c) with c = (k - 1) / (3 h^2) of the hardening spline; corotated is h = 1, c = 0 (k = 1).
        hardening = host_kind[corotated_tets] == KIND_HARDENING
        h, k = host_parameters[corotated_tets, 2], host_parameters[corotated_tets, 3]
        parameters[rows, 2] = np.where(hardening, h, 1.0)
        parameters[rows, 3] = np.where(hardening, (k - 1.0) / (3.0 * np.where(hardening, h, 1.0) ** 2), 0.0)
        #: Per tet its slot, -1 for tets without one (tet_count,) int32, on the device (for
        #: :func:`fem.force_kernels.tet_constants`).
        self.tet_slot = ti.ndarray(ti.i32, len(host_tets))
        self.tet_slot.from_numpy(self.host_tet_slot.astype(np.int32))
        self.tets = ti.ndarray(ti.i32, self.padded * 4)
        self.tets.from_numpy(tets.ravel())
        self.parameters = ti.ndarray(backend.real, self.padded * 4)
        self.parameters.from_numpy(backend.to_real(to_blocked(parameters, self.width)))
        self.x = ti.ndarray(backend.real, vertex_count * 3)
        self.force = ti.ndarray(backend.real, self.padded * 9)
        self.force.fill(0.0)

    def corner_offset(self, slot: np.ndarray, corner: np.ndarray) -> np.ndarray:
        """Where the gather reads corner ``corner`` of slot ``slot`` in ``force`` (int64 arrays): corners 1-3
        at their x component (y and z follow at + 1 and + 2), corner 0 at the slot's first value (the gather
        forms it from the slot's 9)."""
        slot, corner = np.asarray(slot, np.int64), np.asarray(corner, np.int64)
        return slot * 9 + 3 * np.maximum(corner - 1, 0)

    def host_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """(tets, forces): the lane tets (n,) and their corner forces [N] of the last pass, (n, 4, 3) float64,
        corner 0 formed as the gather forms it (in the kernel precision)."""
        stored = self.force.to_numpy().reshape(self.padded, 3, 3)
        forces = np.empty((self.padded, 4, 3), np.float64)
        forces[:, 1:] = stored
        forces[:, 0] = 0.0 - ((stored[:, 0] + stored[:, 1]) + stored[:, 2])
        valid = self.host_slot_tet >= 0
        return self.host_slot_tet[valid], forces[valid]


class ControlLanes:
    """A Control's B and volume-scaled parameters for the lanes (module docstring); padding slots keep the
    Model's (0, 0, 1, 0)."""

    def __init__(self, lanes: ModelLanes):
        self.shape = ti.ndarray(backend.real, lanes.padded * 9)
        self.shape.fill(0.0)
        self.parameters = ti.ndarray(backend.real, lanes.padded * 4)
        self.parameters.copy_from(lanes.parameters)


def corner_forces(model, control, x) -> None:
    """Corner forces [N] of the lane tets of ``model`` at positions ``x`` (a 3-vector field) into
    ``model.lanes.force``: each lane kernel that has slots, one launch each."""
    lanes = model.lanes
    tk.pack_vectors(x, lanes.x, model.serial_vertices)
    arrays = (lanes.x, lanes.tets, control.lanes.shape, control.lanes.parameters, lanes.force)
    precision = backend.config().precision
    with sv.vector_lanes():
        if lanes.snh_blocks[1]:
            sk.snh_forces_lanes(*arrays, *lanes.snh_blocks, lanes.width)
        if lanes.corotated_blocks[1]:
            ck.corotated_forces_lanes(*arrays, *lanes.corotated_blocks, lanes.width, sv.sweeps(precision),
                                      sv.tiny(precision), sv.converged(precision))
