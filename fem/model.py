"""The arena: every body's vertices and tets in flat Taichi fields, plus State and Control.

``ModelBuilder.add_body`` collects meshes and materials on the host; ``finalize`` packs them into one
:class:`Model` with a body table (``body_vertex_start/count``, ``body_tet_start/count``), so one kernel
launch covers all bodies. :class:`State` holds positions and velocities, :class:`Control` the per-step inputs
(pins, per-body accelerations, rest-state stretch). Solver scratch lives in :mod:`fem.solver`.

Units: SI throughout (m, s, kg, Pa).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import taichi as ti

from . import backend
from . import force_kernels as fk
from . import lanes
from . import transfer_kernels as tk
from .materials import Material
from .mesh import TetMesh, determinants
from .paint import tet_material_arrays
from .preconditioner import host_damping_scale

#: Vertices per reduction chunk. Chunks never straddle bodies, so per-body sums do not depend on where a
#: body sits in the arena (a body steps bitwise the same alone or with others).
REDUCTION_CHUNK = 256

DAMPING_MODELS = {"diagonal": 0, "green": 1}

#: Work per element of the heaviest loops of a substep [s], measured serially on one thread of the 2-vCPU
#: machine of docs/performance.md (kernel profiler, a 1,647-tet, 501-vertex arena): a tet loop (the damping
#: product 29 ns, the stresses from the SVD 26 ns), a vertex loop (a gather of the corner forces plus vector
#: updates, 18-20 ns) and a reduction (one add per vertex). :func:`fem.backend.serial_loop` weighs them
#: against the cost of handing a loop to the worker threads.
TET_LOOP_SECONDS = 30e-9
VERTEX_LOOP_SECONDS = 20e-9
SUM_LOOP_SECONDS = 1e-9

LOOPS = ("auto", "serial", "parallel")


@dataclass(frozen=True)
class BodyInfo:
    """One row of the body table (host side)."""

    name: str
    vertex_start: int
    vertex_count: int
    tet_start: int
    tet_count: int
    material: Material
    damping: float
    damping_model: str
    #: Names of the per-tet painted fields (empty when the body is uniform).
    painted: tuple[str, ...] = ()


class ModelBuilder:
    """Collects bodies on the host; ``finalize()`` allocates the arena."""

    def __init__(self):
        self._bodies: list[tuple] = []

    def add_body(self, mesh: TetMesh, material: Material, *, name: str | None = None, damping: float = 0.0,
                 damping_model: str = "green", positions: np.ndarray | None = None,
                 tet_parameters=None) -> int:
        """Add one body; returns its index.

        mesh: rest shape. material: elastic model and density. damping: Rayleigh coefficient k_R [s]
        (damping stress 2 k_R mu eps_dot + k_R lam tr(eps_dot) I). damping_model: "green" (default: Green
        strain rate; zero for rigid spin at any deformation and free of net torque, so it conserves angular
        momentum) or "diagonal" (strain rate in the SVD frame, PhysBAM; it damps the spin of deformed flesh and
        its forces carry a net torque when tets are deformed). Both equal k_R times the linear stiffness at
        rest. positions:
        initial positions [m], shape (vertex_count, 3); default the rest vertices. tet_parameters: painted
        per-tet values, a mapping from a field of ``material`` (youngs_modulus, poisson_ratio, density,
        hardening_strain, ...) or "damping" to an array of shape (tet_count,) (see :mod:`fem.paint`; per-vertex
        paint becomes per-tet with :func:`fem.paint.vertex_to_tet`). Painted density changes the lumped masses,
        painted stiffness the per-tet CFL limit.
        """
        name = name if name is not None else f"body{len(self._bodies)}"
        if any(b[2] == name for b in self._bodies):
            raise ValueError(f"add_body: name {name!r} is already used by another body")
        if not isinstance(mesh, TetMesh):
            raise TypeError(f"add_body {name!r}: mesh must be a fem.TetMesh, got {type(mesh).__name__}")
        if not isinstance(material, Material):
            raise TypeError(f"add_body {name!r}: material must be a fem.materials.Material, "
                            f"got {type(material).__name__}")
        if not (np.isfinite(damping) and damping >= 0.0):
            raise ValueError(f"add_body {name!r}: damping: expected a finite k_R >= 0 [s], got {damping!r}")
        if damping_model not in DAMPING_MODELS:
            raise ValueError(f"add_body {name!r}: damping_model: expected one of {sorted(DAMPING_MODELS)}, "
                             f"got {damping_model!r}")
        if positions is None:
            positions = mesh.vertices
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (mesh.vertex_count, 3) or not np.isfinite(positions).all():
            raise ValueError(f"add_body {name!r}: positions: expected finite values of shape "
                             f"({mesh.vertex_count}, 3), got shape {positions.shape}")
        arrays = tet_material_arrays(material, mesh.tet_count, damping=float(damping),
                                     tet_parameters=tet_parameters, where=f"add_body {name!r}")
        painted = tuple(sorted(tet_parameters or {}))
        self._bodies.append((mesh, material, name, float(damping), damping_model, positions, arrays, painted))
        return len(self._bodies) - 1

    def finalize(self, *, loops: str = "auto") -> "Model":
        """The arena of the bodies added so far; ``loops`` as for :class:`Model`."""
        if not self._bodies:
            raise ValueError("ModelBuilder.finalize: no bodies were added")
        backend.config()  # raises a clear error when taichi is not initialised
        return Model(self._bodies, loops=loops)


def _chunk_table(body_vertex_start: np.ndarray, body_vertex_count: np.ndarray):
    """Chunks of at most REDUCTION_CHUNK vertices inside each body -> (start, end, body_chunk_start)."""
    starts, ends, first = [], [], [0]
    for start, count in zip(body_vertex_start, body_vertex_count):
        for s in range(start, start + count, REDUCTION_CHUNK):
            starts.append(s)
            ends.append(min(s + REDUCTION_CHUNK, start + count))
        first.append(len(starts))
    return np.array(starts, np.int32), np.array(ends, np.int32), np.array(first, np.int32)


@backend.kernel_object
class Model:
    """Static per-vertex and per-tet data of all bodies (read-only after construction).

    Host copies (numpy) of everything are kept as ``host_*`` attributes for tests and output.

    loops: how the kernels run their loops over this arena's tets, vertices and reductions. "auto" (the
    default) runs a class of loops serially on the calling thread where that is faster than handing it to
    the worker threads (:func:`fem.backend.serial_loop`: small arenas on the CPU, every loop with one
    thread, never on CUDA), and lets a Solver time its damping solves both ways, all serial in one launch or
    with these loops (:class:`fem.step_loops.StepLoops`); "serial" and "parallel" force one way for all.
    Both give the same bits. The choice is fixed here, because the kernels are compiled for it:
    ``serial_tets``, ``serial_vertices`` and ``serial_sums`` (bool).
    """

    def __init__(self, bodies, *, loops: str = "auto"):
        if loops not in LOOPS:
            raise ValueError(f"Model loops: expected one of {', '.join(LOOPS)}, got {loops!r}")
        rows, verts, tets, rest_inv, volumes, masses, kinds, params, lame, damp, damp_model = \
            [], [], [], [], [], [], [], [], [], [], []
        tet_cfl = []
        v0 = t0 = 0
        for mesh, material, name, damping, damping_model, positions, arrays, painted in bodies:
            rows.append(BodyInfo(name, v0, mesh.vertex_count, t0, mesh.tet_count, material, damping,
                                 damping_model, painted))
            verts.append(positions)
            tets.append(mesh.tets.astype(np.int64) + v0)
            rest_inv.append(mesh.rest_inverse)
            volumes.append(mesh.rest_volumes)
            masses.append(mesh.vertex_masses(arrays.density if "density" in painted else material.density))
            kinds.append(np.full(mesh.tet_count, material.kind, np.int32))
            params.append(arrays.parameters)
            lame.append(arrays.lame)
            damp.append(arrays.damping)
            damp_model.append(np.full(mesh.tet_count, DAMPING_MODELS[damping_model], np.int32))
            # Explicit-step limit per tet: min rest altitude over the P-wave speed (fem-anchors 2.2).
            tet_cfl.append(mesh.min_altitudes * np.sqrt(arrays.density / arrays.cfl_modulus))
            v0 += mesh.vertex_count
            t0 += mesh.tet_count
        self.bodies: tuple[BodyInfo, ...] = tuple(rows)
        self.body_count = len(rows)
        self.vertex_count = v0
        self.tet_count = t0
        self.host_rest_positions = np.concatenate(verts)
        self.host_tets = np.concatenate(tets).astype(np.int32)
        self.host_rest_inverse = np.concatenate(rest_inv)
        self.host_rest_volume = np.concatenate(volumes)
        self.host_mass = np.concatenate(masses)
        self.host_material_kind = np.concatenate(kinds)
        self.host_material_parameters = np.concatenate(params)
        self.host_lame = np.concatenate(lame)
        self.host_damping = np.concatenate(damp)
        self.host_damping_model = np.concatenate(damp_model)
        self.host_tet_cfl_dt = np.concatenate(tet_cfl)
        #: Per vertex: a third of the trace of the damping operator's diagonal block at rest [N s/m]
        #: (vertex_count,), for the damping CG's preconditioner (:mod:`fem.preconditioner`).
        self.host_damping_scale = host_damping_scale(self.host_tets, self.host_rest_inverse,
                                                     self.host_rest_volume, self.host_lame, self.host_damping, v0)
        #: Per tet: whether it needs the SVD of F, for a corotated material (kinds 0, 1) or diagonal damping
        #: (which works in the SVD frame). The others (neo-Hookean kinds, no diagonal damping) always take
        #: the invariant form with no SVD, whatever else shares the arena, so a body steps the same bits
        #: alone or with others.
        self.host_tet_needs_svd = (np.isin(self.host_material_kind, (0, 1))
                                   | ((self.host_damping > 0.0) & (self.host_damping_model == 0)))
        self.needs_svd = bool(self.host_tet_needs_svd.any())
        #: Whether some tet has Green damping (its damping products read F from the last elastic pass).
        self.has_green_damping = bool(((self.host_damping > 0.0) & (self.host_damping_model == 1)).any())
        #: Per tet: whether its elastic forces come from the SIMD lanes (:mod:`fem.lanes`: stable neo-Hookean
        #: tets that need no SVD, and corotated tets without diagonal damping, on the CPU), again per tet so a
        #: body takes the same path in any arena. The other tets that need no SVD take the scalar invariant
        #: pass, the other tets that need it the scratch SVD passes.
        diagonal = (self.host_damping > 0.0) & (self.host_damping_model == 0)
        snh_lanes, corotated_lanes = lanes.host_lane_paths(self.host_material_kind, self.host_tet_needs_svd,
                                                           diagonal)
        self.host_tet_lanes = snh_lanes | corotated_lanes
        self.has_invariant_tets = not bool(self.host_tet_needs_svd.all())
        self.has_scalar_invariant_tets = bool((~self.host_tet_needs_svd & ~self.host_tet_lanes).any())
        #: Whether some tet takes the scratch SVD passes of :func:`fem.force_kernels.elastic_tet_forces`.
        self.has_scratch_svd_tets = bool((self.host_tet_needs_svd & ~self.host_tet_lanes).any())
        self.host_body_vertex_start = np.array([b.vertex_start for b in rows], np.int32)
        self.host_body_vertex_count = np.array([b.vertex_count for b in rows], np.int32)
        self.host_body_tet_start = np.array([b.tet_start for b in rows], np.int32)
        self.host_body_tet_count = np.array([b.tet_count for b in rows], np.int32)
        self.host_vertex_body = np.repeat(np.arange(len(rows), dtype=np.int32), self.host_body_vertex_count)
        self.host_tet_body = np.repeat(np.arange(len(rows), dtype=np.int32), self.host_body_tet_count)
        offsets, entries = [], []
        for (mesh, *_), row in zip(bodies, rows):
            off, ent = mesh.vertex_tet_incidence
            offsets.append(off[:-1].astype(np.int64) + 4 * row.tet_start)
            entries.append(ent.astype(np.int64) + 4 * row.tet_start)
        self.host_incidence_offsets = np.append(np.concatenate(offsets), 4 * t0).astype(np.int32)
        self.host_incidence_entries = np.concatenate(entries).astype(np.int32)
        # Each vertex's entries of non-lane tets first, then those of lane tets at their corner 0, then those of
        # lane tets at corners 1-3 (each part in incidence order), so the elastic gather reads the two force
        # buffers, and forms the lanes' corner 0 (fem.lanes), in three plain loops: a per-entry branch between
        # the buffers took 7.2 against 3.0 ms at 1M tets. Lanes are a property of a body's own tets, so the
        # order, and the bits, are the same whatever shares the arena.
        entry_vertex = np.repeat(np.arange(v0), np.diff(self.host_incidence_offsets))
        entry_lanes = self.host_tet_lanes[self.host_incidence_entries // 4]
        entry_part = np.where(entry_lanes, np.where(self.host_incidence_entries % 4 == 0, 1, 2), 0)
        order = np.lexsort((entry_part, entry_vertex))  # stable: incidence order within each part
        self.host_incidence_entries = self.host_incidence_entries[order]
        part_counts = [np.bincount(entry_vertex[entry_part == k], minlength=v0) for k in (0, 1)]
        self.host_incidence_split = (self.host_incidence_offsets[:-1] + part_counts[0]).astype(np.int32)
        #: Per vertex, where its lane entries at corners 1-3 start (V,) int32: [split, lane_split) are lane
        #: corners 0, formed in the gather.
        self.host_incidence_lane_split = (self.host_incidence_split + part_counts[1]).astype(np.int32)
        #: The lane arrays (:class:`fem.lanes.ModelLanes`), or None where no tet takes the lanes.
        self.lanes = (lanes.ModelLanes(self.host_tets, self.host_material_parameters, self.host_material_kind,
                                       snh_lanes, corotated_lanes, v0) if self.host_tet_lanes.any() else None)
        # The lane part of each vertex's list, as where the gather finds the corner in the lane buffer: a corner
        # 1-3's x (y and z follow it), a corner 0's slot (whose 9 values the gather sums).
        self.host_incidence_lane_entries = np.zeros(1, np.int32)
        #: Slots per lane block (1 where there are no lanes): the row stride of the blocked lane arrays.
        self.lane_width = self.lanes.width if self.lanes is not None else 1
        if self.lanes is not None:
            slot = self.lanes.host_tet_slot[self.host_incidence_entries // 4]
            offset = self.lanes.corner_offset(slot, self.host_incidence_entries % 4)
            self.host_incidence_lane_entries = np.where(slot >= 0, offset, -1).astype(np.int32)
        chunk_start, chunk_end, body_chunk = _chunk_table(self.host_body_vertex_start,
                                                          self.host_body_vertex_count)
        self.chunk_count = len(chunk_start)
        self.host_chunk_start = chunk_start
        #: "auto", "serial" or "parallel", as given (:class:`fem.step_loops.StepLoops` measures the damping
        #: solves of an "auto" arena).
        self.loops = loops
        if loops == "auto":
            self.serial_tets = backend.serial_loop(self.tet_count, TET_LOOP_SECONDS)
            self.serial_vertices = backend.serial_loop(self.vertex_count, VERTEX_LOOP_SECONDS)
            self.serial_sums = backend.serial_loop(self.vertex_count, SUM_LOOP_SECONDS)
        else:
            self.serial_tets = self.serial_vertices = self.serial_sums = loops == "serial"

        V, T, B, C = self.vertex_count, self.tet_count, self.body_count, self.chunk_count
        self.vertex_mass = ti.field(float, V)
        self.vertex_damping_scale = ti.field(float, V)
        self.body_mass = ti.field(float, B)
        self.vertex_body = ti.field(ti.i32, V)
        self.vertex_incidence_offsets = ti.field(ti.i32, V + 1)
        self.vertex_incidence_entries = ti.field(ti.i32, 4 * T)
        self.vertex_incidence_split = ti.field(ti.i32, V)
        self.vertex_incidence_lane_split = ti.field(ti.i32, V)
        self.vertex_incidence_lane_entries = ti.field(ti.i32, len(self.host_incidence_lane_entries))
        self.tet_indices = ti.Vector.field(4, ti.i32, T)
        self.tet_body = ti.field(ti.i32, T)
        self.tet_needs_svd = ti.field(ti.i32, T)
        self.tet_lanes = ti.field(ti.i32, T)
        self.tet_rest_inverse = ti.Matrix.field(3, 3, float, T)
        self.tet_rest_volume = ti.field(float, T)
        self.tet_material_kind = ti.field(ti.i32, T)
        self.tet_material_parameters = ti.Vector.field(4, float, T)
        self.tet_lame = ti.Vector.field(2, float, T)
        self.tet_damping = ti.field(float, T)
        self.tet_damping_model = ti.field(ti.i32, T)
        self.chunk_start = ti.field(ti.i32, C)
        self.chunk_end = ti.field(ti.i32, C)
        self.body_chunk_start = ti.field(ti.i32, B + 1)
        self.body_vertex_start = ti.field(ti.i32, B)
        self.body_vertex_count = ti.field(ti.i32, B)

        self.vertex_mass.from_numpy(backend.to_real(self.host_mass))
        self.vertex_damping_scale.from_numpy(backend.to_real(self.host_damping_scale))
        self.body_mass.from_numpy(backend.to_real(np.array([self.host_mass[self.body_slice(b)].sum()
                                                            for b in range(self.body_count)])))
        self.vertex_body.from_numpy(self.host_vertex_body)
        self.vertex_incidence_offsets.from_numpy(self.host_incidence_offsets)
        self.vertex_incidence_entries.from_numpy(self.host_incidence_entries)
        self.vertex_incidence_split.from_numpy(self.host_incidence_split)
        self.vertex_incidence_lane_split.from_numpy(self.host_incidence_lane_split)
        self.vertex_incidence_lane_entries.from_numpy(self.host_incidence_lane_entries)
        self.tet_indices.from_numpy(self.host_tets)
        self.tet_body.from_numpy(self.host_tet_body)
        self.tet_needs_svd.from_numpy(self.host_tet_needs_svd.astype(np.int32))
        self.tet_lanes.from_numpy(self.host_tet_lanes.astype(np.int32))
        #: The lane corner forces the elastic gather reads (a 3-element stand-in where there are no lanes).
        self.lane_force = self.lanes.force if self.lanes is not None else ti.ndarray(backend.real, 3)
        self.tet_rest_inverse.from_numpy(backend.to_real(self.host_rest_inverse))
        self.tet_rest_volume.from_numpy(backend.to_real(self.host_rest_volume))
        self.tet_material_kind.from_numpy(self.host_material_kind)
        self.tet_material_parameters.from_numpy(backend.to_real(self.host_material_parameters))
        self.tet_lame.from_numpy(backend.to_real(self.host_lame))
        self.tet_damping.from_numpy(backend.to_real(self.host_damping))
        self.tet_damping_model.from_numpy(self.host_damping_model)
        self.chunk_start.from_numpy(chunk_start)
        self.chunk_end.from_numpy(chunk_end)
        self.body_chunk_start.from_numpy(body_chunk)
        self.body_vertex_start.from_numpy(self.host_body_vertex_start)
        self.body_vertex_count.from_numpy(self.host_body_vertex_count)

    @property
    def cfl_dt(self) -> float:
        """Largest stable explicit step [s] at cfl number 1 (rest state, hardening tangent)."""
        return float(self.host_tet_cfl_dt.min())

    def body_index(self, name: str) -> int:
        for i, b in enumerate(self.bodies):
            if b.name == name:
                return i
        raise KeyError(f"no body named {name!r}; bodies are {[b.name for b in self.bodies]}")

    def body_slice(self, i_body: int) -> slice:
        b = self.bodies[i_body]
        return slice(b.vertex_start, b.vertex_start + b.vertex_count)

    def state(self) -> "State":
        """A new State at the bodies' initial positions, at rest."""
        s = State(self.vertex_count, serial=self.serial_vertices)
        s.x.from_numpy(backend.to_real(self.host_rest_positions))
        s.v.fill(0.0)
        return s

    def control(self) -> "Control":
        return Control(self)


#: The source of State versions (:class:`State`), unique in the process.
_STATE_VERSIONS = itertools.count(1)


@backend.kernel_object
class State:
    """Positions ``x`` [m] and velocities ``v`` [m/s] of every arena vertex, shape (vertex_count, 3).

    serial: copy to and from numpy on the calling thread (its Model's ``serial_vertices``; the same values).
    ``version`` is new, unique across States, at creation and at each overwrite through :meth:`set` and
    :meth:`copy_from` (a :class:`fem.solver.Solver` warm-starts its damping solves only from the State its
    last step ended in, unchanged since).
    """

    def __init__(self, vertex_count: int, *, serial: bool = False):
        self.vertex_count = vertex_count
        self.serial = bool(serial)
        self.version = next(_STATE_VERSIONS)
        self.x = ti.Vector.field(3, float, vertex_count)
        self.v = ti.Vector.field(3, float, vertex_count)

    def positions(self) -> np.ndarray:
        return self._download(self.x)

    def velocities(self) -> np.ndarray:
        return self._download(self.v)

    def positions_and_velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`positions`, :meth:`velocities`) in one launch: each (vertex_count, 3) float64."""
        out = np.empty((2, self.vertex_count, 3), np.float64 if backend.real == ti.f64 else np.float32)
        tk.download_vector_pairs(self.x, self.v, out, self.serial)
        out = out.astype(np.float64, copy=False)
        return out[0], out[1]

    def _download(self, field) -> np.ndarray:
        out = np.empty((self.vertex_count, 3), np.float64 if backend.real == ti.f64 else np.float32)
        tk.download_vectors(field, out, self.serial)
        return out.astype(np.float64, copy=False)

    def set(self, *, positions: np.ndarray | None = None, velocities: np.ndarray | None = None) -> None:
        """Overwrite positions [m] and/or velocities [m/s], each shape (vertex_count, 3)."""
        for label, value, field in (("positions", positions, self.x), ("velocities", velocities, self.v)):
            if value is None:
                continue
            value = np.asarray(value, dtype=np.float64)
            if value.shape != (self.vertex_count, 3) or not np.isfinite(value).all():
                raise ValueError(f"State.set: {label}: expected finite values of shape "
                                 f"({self.vertex_count}, 3), got shape {value.shape}")
            tk.upload_vectors(backend.to_real(value), field, self.serial)
            self.version = next(_STATE_VERSIONS)

    def copy_from(self, other: "State") -> None:
        tk.copy_vector_pairs(other.x, other.v, self.x, self.v, self.serial)
        self.version = next(_STATE_VERSIONS)


@backend.kernel_object
class Control:
    """Per-step inputs.

    vertex_pinned: 1 for kinematic vertices, shape (vertex_count,); they move with vertex_pin_velocity
    [m/s] and ignore forces. body_acceleration: external acceleration per body [m/s^2] added to gravity,
    shape (body_count, 3). tet_rest_stretch_inverse: Fp^-1 of the rest-state modification (Irving 2004 sec. 6,
    WALL-E rest targeting), shape (tet_count, 3, 3); the identity leaves the rest shape as meshed.
    Target springs (fem-anchors 2.3), per vertex, for the end of the step: vertex_target_position [m],
    vertex_target_velocity [m/s], vertex_target_stiffness k [1/s^2] and vertex_target_damping c [1/s], both
    per unit mass so a spring behaves the same at any mesh resolution; zero (the default) switches a vertex's
    spring off.

    Derived from the rest stretch whenever it is set (:func:`fem.force_kernels.tet_constants`), per tet:
    tet_shape B = Dm^-1 Fp^-1 (tet_count, 3, 3) [1/m], tet_volume V0 det Fp [m^3] and
    tet_damping_coefficients (2 k_R mu, k_R lam) V0 det Fp (tet_count, 2) [Pa s m^3]; and where the Model has
    SIMD-lane tets, flat copies of B and of the lane parameters times V0' in ``lanes``
    (:class:`fem.lanes.ControlLanes`).
    """

    def __init__(self, model: Model):
        self.model = model
        self.vertex_pinned = ti.field(ti.i32, model.vertex_count)
        self.vertex_pin_velocity = ti.Vector.field(3, float, model.vertex_count)
        self.body_acceleration = ti.Vector.field(3, float, model.body_count)
        self.tet_rest_stretch_inverse = ti.Matrix.field(3, 3, float, model.tet_count)
        self.tet_shape = ti.Matrix.field(3, 3, float, model.tet_count)
        self.tet_volume = ti.field(float, model.tet_count)
        self.tet_damping_coefficients = ti.Vector.field(2, float, model.tet_count)
        self.vertex_target_position = ti.Vector.field(3, float, model.vertex_count)
        self.vertex_target_velocity = ti.Vector.field(3, float, model.vertex_count)
        self.vertex_target_stiffness = ti.field(float, model.vertex_count)
        self.vertex_target_damping = ti.field(float, model.vertex_count)
        #: B and the V0'-scaled parameters for the SIMD lanes (:class:`fem.lanes.ControlLanes`), or None.
        self.lanes = lanes.ControlLanes(model.lanes) if model.lanes is not None else None
        # Stand-ins for the arguments of fk.tet_constants that a call does not use.
        self._no_lanes = (ti.ndarray(ti.i32, 1), ti.ndarray(backend.real, 1)) if model.lanes is None else None
        self._no_stretch = backend.to_real(np.zeros((1, 3, 3)))
        self.reset()

    def reset(self) -> None:
        """Back to the state of a new Control: no targets, no pins, no body accelerations, identity rest
        stretch. Reusing one Control (and one State) keeps the kernels compiled for them."""
        model = self.model
        self.vertex_target_position.fill(0.0)
        self.vertex_target_velocity.fill(0.0)
        self.vertex_target_stiffness.fill(0.0)
        self.vertex_target_damping.fill(0.0)
        #: True once any target spring gain was set (the step skips the spring pass until then).
        self.has_targets = False
        self.vertex_pinned.fill(0)
        self.vertex_pin_velocity.fill(0.0)
        self.body_acceleration.fill(0.0)
        self._derive_tet_constants(backend.to_real(np.broadcast_to(np.eye(3), (model.tet_count, 3, 3))))

    def pin(self, vertex_indices, *, velocity=(0.0, 0.0, 0.0)) -> None:
        """Make arena vertices kinematic, moving at ``velocity`` [m/s] (one (3,) or (k, 3))."""
        idx = np.asarray(vertex_indices, dtype=np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= self.model.vertex_count):
            raise ValueError(f"Control.pin: vertex indices must be in [0, {self.model.vertex_count}), "
                             f"got range [{idx.min()}, {idx.max()}]")
        pinned = self.vertex_pinned.to_numpy()
        pinned[idx] = 1
        self.vertex_pinned.from_numpy(pinned)
        vel = self.vertex_pin_velocity.to_numpy().astype(np.float64)
        vel[idx] = np.broadcast_to(np.asarray(velocity, np.float64), (idx.size, 3))
        self.vertex_pin_velocity.from_numpy(backend.to_real(vel))

    def set_body_acceleration(self, i_body: int, acceleration) -> None:
        """External acceleration [m/s^2] (3,) of body ``i_body``, added to gravity."""
        self.set_body_accelerations([i_body], [acceleration])

    def set_body_accelerations(self, bodies, accelerations) -> None:
        """External accelerations [m/s^2] (k, 3) of the bodies ``bodies`` (k,), in one upload; the others keep
        theirs."""
        bodies = np.asarray(bodies, dtype=np.int64).reshape(-1)
        values = np.asarray(accelerations, dtype=np.float64).reshape(-1, 3)
        if len(values) != len(bodies) or not np.isfinite(values).all() or \
                ((bodies < 0) | (bodies >= self.model.body_count)).any():
            raise ValueError(f"Control.set_body_accelerations: expected finite (k, 3) accelerations for k body "
                             f"indices in [0, {self.model.body_count}), got {len(bodies)} bodies and values of "
                             f"shape {np.shape(accelerations)}")
        acc = self.body_acceleration.to_numpy().astype(np.float64)
        acc[bodies] = values
        self.body_acceleration.from_numpy(backend.to_real(acc))

    def set_rest_stretch_inverse(self, values: np.ndarray, *, validate: bool = True) -> None:
        """Fp^-1 per tet, shape (tet_count, 3, 3), symmetric positive definite.

        validate=False skips the finiteness and determinant checks (the shape is always checked), for a caller
        whose values are positive definite by construction and checked where they came in: a crowd shot sets
        convex blends of its cycles' rest stretches every substep (checked when the cycles are loaded), where
        the two checks cost 8 ms a substep for 200k tets."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.model.tet_count, 3, 3) or (validate and not np.isfinite(values).all()):
            raise ValueError(f"Control.set_rest_stretch_inverse: expected finite (tet_count, 3, 3) = "
                             f"({self.model.tet_count}, 3, 3), got {values.shape}")
        if validate and (determinants(values) <= 0).any():
            raise ValueError("Control.set_rest_stretch_inverse: every Fp^-1 must have positive determinant")
        self._derive_tet_constants(backend.to_real(values))

    def _derive_tet_constants(self, stretch_inverse: np.ndarray | None = None) -> None:
        """The per-tet constants (and the lanes' copies) from the rest stretch: ``stretch_inverse``
        (tet_count, 3, 3) in the kernel precision, uploaded in the same launch, or the one already held."""
        upload = stretch_inverse is not None
        if not upload:
            stretch_inverse = self._no_stretch
        lanes = self.lanes
        if lanes is None:
            fk.tet_constants(self.model, self, stretch_inverse, self._no_lanes[0], self._no_lanes[1],
                             self._no_lanes[1], self._no_lanes[1], upload, False)
        else:
            fk.tet_constants(self.model, self, stretch_inverse, self.model.lanes.tet_slot,
                             self.model.lanes.parameters, lanes.shape, lanes.parameters, upload, True)

    def set_targets(self, *, positions=None, velocities=None, stiffness=None, damping=None) -> None:
        """Target springs: positions [m] and velocities [m/s] (vertex_count, 3); stiffness [1/s^2] and
        damping [1/s] per unit mass, scalars or (vertex_count,), finite and >= 0. Omitted ones are kept."""
        n = self.model.vertex_count
        given = []
        for label, value, field in (("positions", positions, self.vertex_target_position),
                                    ("velocities", velocities, self.vertex_target_velocity)):
            if value is None:
                continue
            value = np.asarray(value, dtype=np.float64)
            if value.shape != (n, 3) or not np.isfinite(value).all():
                raise ValueError(f"Control.set_targets: {label}: expected finite values of shape {(n, 3)}, "
                                 f"got shape {value.shape}")
            given.append((value, field))
        if len(given) == 2:  # both in one launch (a crowd shot sets both every substep), one copy of each
            both = np.stack([given[0][0], given[1][0]], dtype=np.float64 if backend.real == ti.f64 else np.float32)
            tk.upload_vector_pairs(both, self.vertex_target_position, self.vertex_target_velocity,
                                   self.model.serial_vertices)
        elif given:
            value, field = given[0]
            tk.upload_vectors(backend.to_real(value), field, self.model.serial_vertices)
        for label, value, field in (("stiffness", stiffness, self.vertex_target_stiffness),
                                    ("damping", damping, self.vertex_target_damping)):
            if value is None:
                continue
            value = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,))
            if not (np.isfinite(value).all() and (value >= 0).all()):
                raise ValueError(f"Control.set_targets: {label}: expected finite gains >= 0 per unit mass, "
                                 f"shape () or ({n},)")
            field.from_numpy(backend.to_real(value.copy()))
            self.has_targets = self.has_targets or bool(value.any())
