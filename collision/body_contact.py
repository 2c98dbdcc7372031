"""Two-way contact between the soft bodies of one arena, applied to the State after each solver substep.

Usage, per substep (or through :func:`collision.advance`, which does exactly this)::

    contact = collision.BodyContact(model, friction=0.5)
    solver.step(state, state, control, dt, colliders=colliders)
    contact.resolve(state, dt)

``resolve`` refits the body proxies and finds candidate pairs with the FCL broadphase
(:class:`collision.broadphase.Broadphase`), locates every surface vertex of every body in the deformed tets
of its candidate partners (one launch for all pairs), and applies equal and opposite velocity impulses at
each contact point (:mod:`collision.body_contact_kernels`), with Coulomb friction.

Why after the step and not inside it: the solver's only contact hook, ``detect(model, constraints, x, w,
dt)``, prescribes one vertex's velocity against a kinematic surface; a two-way contact couples a vertex to
four vertices of another body, which the per-vertex constraint cannot express without losing momentum. As
a correction after the step it conserves linear and angular momentum exactly, but it is one step late
(penetration up to about the relative speed times dt before the push-out) and the push-out is a velocity
(up to ``max_push_speed``), so bodies separate with that velocity: resting stacks between bodies show a
small bounce of order g dt^2 / dt. Self-contact within one body is not handled.
"""

from __future__ import annotations

import numpy as np

from fem.mesh import boundary_faces


class BodyContact:
    """Contact between every pair of bodies of ``model`` whose proxies overlap.

    friction: Coulomb coefficient between bodies (static and kinetic). max_push_speed: largest separating
    speed [m/s] a contact imposes to undo penetration. iterations: Gauss-Seidel sweeps over the contacts
    per substep. margin: broadphase box inflation [m] (0 is exact for the inside test used here).
    cell_size: spatial-hash cell [m] (default 1.5 x the largest rest tet extent).
    After :meth:`resolve`: ``contact_count``, ``max_depth`` [m] (deepest penetration found, before the
    response) and ``broadphase`` (its ``pairs``).
    """

    def __init__(self, model, *, friction: float = 0.5, max_push_speed: float = 5.0, iterations: int = 4,
                 margin: float = 0.0, cell_size: float | None = None):
        import taichi as ti

        from .broadphase import Broadphase

        if not (np.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"BodyContact.friction: expected a finite coefficient >= 0, got {friction!r}")
        if not (np.isfinite(max_push_speed) and max_push_speed > 0.0):
            raise ValueError(f"BodyContact.max_push_speed: expected a finite speed > 0 [m/s], "
                             f"got {max_push_speed!r}")
        if int(iterations) < 1:
            raise ValueError(f"BodyContact.iterations: expected >= 1, got {iterations!r}")
        self.model = model
        self.friction = float(friction)
        self.max_push_speed = float(max_push_speed)
        self.iterations = int(iterations)
        self.broadphase = Broadphase(model, margin=margin)
        tets = model.host_tets
        rest = model.host_rest_positions
        faces, face_start, surface, surface_body = [], [0], [], []
        for b in range(model.body_count):
            ts, tc = model.host_body_tet_start[b], model.host_body_tet_count[b]
            body_faces = boundary_faces(tets[ts:ts + tc])  # global vertex indices
            faces.append(body_faces)
            face_start.append(face_start[-1] + len(body_faces))
            verts = np.unique(body_faces)
            surface.append(verts)
            surface_body.append(np.full(len(verts), b))
        faces = np.concatenate(faces).astype(np.int32)
        surface = np.concatenate(surface).astype(np.int32)
        extent = np.ptp(rest[tets], axis=1).max()
        self.cell_size = float(cell_size) if cell_size is not None else 1.5 * float(extent)
        table = 1 << int(np.ceil(np.log2(max(2 * model.tet_count, 64))))
        self._mask = table - 1
        B, S, T = model.body_count, len(surface), model.tet_count
        self.surface_vertex_count = S
        self._surface = ti.field(ti.i32, S)
        self._surface_body = ti.field(ti.i32, S)
        self._face = ti.Vector.field(3, ti.i32, len(faces))
        self._face_start = ti.field(ti.i32, B + 1)
        self._tet_body = ti.field(ti.i32, T)
        self._active = ti.field(ti.i32, B)
        self._pair_mask = ti.field(ti.i32, B * B)
        self._count = ti.field(ti.i32, table)
        self._start = ti.field(ti.i32, table + 1)
        self._cursor = ti.field(ti.i32, table)
        self._capacity = 8 * T
        self._entries = ti.field(ti.i32, self._capacity)
        self._rec_tet = ti.field(ti.i32, S)
        self._rec_bary = ti.Vector.field(4, float, S)
        self._rec_normal = ti.Vector.field(3, float, S)
        self._rec_depth = ti.field(float, S)
        self._surface.from_numpy(surface)
        self._surface_body.from_numpy(np.concatenate(surface_body).astype(np.int32))
        self._face.from_numpy(faces)
        self._face_start.from_numpy(np.array(face_start, np.int32))
        self._tet_body.from_numpy(model.host_tet_body.astype(np.int32))
        self.contact_count = 0
        self.max_depth = 0.0

    def resolve(self, state, dt: float, *, pairs=None) -> int:
        """Find the contacts at ``state.x`` and apply their impulses to ``state.v``; returns the count.

        pairs: candidate body pairs (P, 2) found elsewhere (the shot's ranks gather every body's box and find
        them once); None: this contact's own broadphase finds them at ``state.x``."""
        import taichi as ti

        from . import body_contact_kernels as kk

        if not (dt > 0.0 and np.isfinite(dt)):
            raise ValueError(f"BodyContact.resolve: dt must be finite and > 0, got {dt}")
        pairs = self.broadphase.update(state) if pairs is None else np.asarray(pairs, np.int64).reshape(-1, 2)
        self.contact_count, self.max_depth = 0, 0.0
        if len(pairs) == 0:
            return 0
        B = self.model.body_count
        mask = np.zeros((B, B), np.int32)
        mask[pairs[:, 0], pairs[:, 1]] = mask[pairs[:, 1], pairs[:, 0]] = 1
        self._pair_mask.from_numpy(mask.ravel())
        self._active.from_numpy(mask.any(axis=1).astype(np.int32))
        h = self.cell_size
        kk.grid_count(self.model, state.x, self._tet_body, self._active, self._count, h, self._mask)
        total = int(kk.grid_prefix(self._count, self._start, self._cursor))
        if total > self._capacity:
            # Deformed tets spanning many cells: grow once (a new field recompiles the fill and the query).
            self._capacity = int(1.5 * total)
            self._entries = ti.field(ti.i32, self._capacity)
        kk.grid_fill(self.model, state.x, self._tet_body, self._active, self._cursor, self._entries, h,
                     self._mask)
        self.contact_count = int(kk.detect(
            self.model, state.x, self._tet_body, self._surface, self._surface_body, self._active,
            self._pair_mask, self._face, self._face_start, self._start, self._entries, self._rec_tet,
            self._rec_bary, self._rec_normal, self._rec_depth, h, self._mask, B))
        if self.contact_count:
            self.max_depth = float(kk.max_depth(self._rec_tet, self._rec_depth))
            for _ in range(self.iterations):
                kk.respond(self.model, state.v, self._surface, self._rec_tet, self._rec_bary, self._rec_normal,
                           self._rec_depth, float(dt), self.friction, self.max_push_speed)
        return self.contact_count
