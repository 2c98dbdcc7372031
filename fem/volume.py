"""Nodal volume conservation by projection (Irving, Schroeder, Fedkiw, SIGGRAPH 2007; fem-anchors.md 2.5).

Flesh is nearly incompressible. Getting that from a large Lame lambda makes the explicit step tiny (the
P-wave speed grows as 1/sqrt(1 - 2 nu)); instead the elastic model stays soft (nu ~ 0) and the velocities are
projected so that every *nodal* volume V_p = 1/4 sum_{t ∋ p} V_t keeps its rest value. Nodal, not per-tet,
constraints avoid the locking of linear tets (one constraint per vertex, three unknowns per vertex).

With J = d V_nodal / d x the projection solves (J S M^-1 S J^T) lam = w (J v - r) by conjugate residual
with a diagonal preconditioner, matrix-free, per body, and sets v <- v - S M^-1 S J^T lam, so afterwards
(J v)_p = (1 - w_p) (J v_old)_p + w_p r_p. The solver calls it twice per substep:

- position update, on v^{n+1/2} at x^n, after the contacts: r_p = clamp(V_rest,p - V_p, +-V_rest,p dt rate)
  / dt, so the step lands on the rest volume to first order while drift is recovered at a bounded rate;
- velocity update, on v^{n+1} at x^{n+1}: r = 0, so the final velocity is divergence-free.

S is the per-vertex filter of the kinematic constraints: pinned vertices, vertices the solver holds fully
(pins, sticking contacts) and vertices with a target spring (stiffness > 0) are not moved (S = 0; they act
as infinitely heavy, so the projection can only move their neighbours); sliding contacts move only
tangentially (S = I - n n^T), so the projection never pushes a vertex into a collider it touches. Because the
corner gradients of every tet sum to zero and carry no torque, the projection changes neither the linear nor
the angular momentum of a body with no held vertices. The rest volume is V0 det Fp, so rest-state control
(Control.tet_rest_stretch_inverse) changes the volume the projection aims at.

Weight w_p in [0, 1]: the fraction of vertex p's volume-rate error removed per projection (1: full
incompressibility; 0: the vertex's nodal volume is not constrained). Bodies not selected get weight 0.
"""

from __future__ import annotations

import math

import numpy as np
import taichi as ti

from . import backend
from . import volume_kernels as vk
from .model import Control, Model, State

#: CR iterations between convergence checks (each check waits for the device).
CHECK_EVERY = 4


@backend.kernel_object
class VolumeProjection:
    """Irving 2007 nodal volume projection for some or all bodies of a :class:`fem.model.Model`.

    bodies: body indices to conserve, or None for all. vertex_weight: per arena vertex weight in [0, 1],
    shape (vertex_count,), e.g. painted (default 1); vertices of bodies not listed get 0.
    recovery_rate: largest volume error recovered per second, as a fraction of each nodal rest volume
    [1/s] (the position update corrects at most rate * dt of V_rest per substep). tolerance: reduction of the
    preconditioned residual (z . A z, its part in the range of A) at which each body's CR stops. max_iterations: cap per projection.

    Pass it to :class:`fem.solver.Solver` (``volume=``); :meth:`project` runs one projection on its own.
    """

    def __init__(self, model: Model, *, bodies=None, vertex_weight=None, recovery_rate: float = 10.0,
                 tolerance: float = 1e-3, max_iterations: int = 100):
        if not (math.isfinite(recovery_rate) and recovery_rate >= 0.0):
            raise ValueError(f"VolumeProjection.recovery_rate: expected a finite rate >= 0 [1/s], "
                             f"got {recovery_rate!r}")
        if not (0.0 < tolerance < 1.0):
            raise ValueError(f"VolumeProjection.tolerance: expected 0 < tolerance < 1, got {tolerance!r}")
        if int(max_iterations) < 1:
            raise ValueError(f"VolumeProjection.max_iterations: expected >= 1, got {max_iterations!r}")
        self.model = model
        self.recovery_rate = float(recovery_rate)
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self._floor = 64.0 * float(np.finfo(np.float64 if backend.config().precision == "f64"
                                              else np.float32).eps)
        #: CR iterations of the last position and velocity projections (max over bodies).
        self.last_iterations = (0, 0)
        V, T, B, C = model.vertex_count, model.tet_count, model.body_count, model.chunk_count
        scalar = lambda n: ti.field(float, n)  # noqa: E731 - a local allocation shorthand
        self.vertex_weight = scalar(V)
        self.vertex_kind = ti.field(ti.i32, V)
        (self.vertex_volume, self.vertex_rest_volume, self.vertex_pinv, self.vertex_lam, self.vertex_r,
         self.vertex_z, self.vertex_p, self.vertex_az, self.vertex_ap, self.vertex_term,
         self.vertex_aux) = (scalar(V) for _ in range(11))
        self.vertex_y = ti.Vector.field(3, float, V)
        self.tet_grad = ti.Vector.field(3, float, (T, 4))
        (self.tet_volume, self.tet_rest_volume, self.tet_divergence, self.tet_diag, self.tet_diag_free,
         self.tet_q) = (scalar(T) for _ in range(6))
        self.chunk_a, self.chunk_b = scalar(C), scalar(C)
        self.body_rho, self.body_threshold, self.body_alpha, self.body_tolerance = (scalar(B) for _ in range(4))
        self.body_active = ti.field(ti.i32, B)
        self._constraints = None
        self.set_weights(bodies=bodies, vertex_weight=vertex_weight)

    def set_weights(self, *, bodies=None, vertex_weight=None) -> None:
        """Switch bodies on or off (indices, or None for all) and set the per-vertex weight (vertex_count,)
        in [0, 1] (None: 1). Takes effect at the next projection."""
        m = self.model
        if vertex_weight is None:
            weight = np.ones(m.vertex_count)
        else:
            weight = np.asarray(vertex_weight, dtype=np.float64)
            if weight.shape != (m.vertex_count,) or not np.isfinite(weight).all() \
                    or (weight < 0).any() or (weight > 1).any():
                raise ValueError(f"VolumeProjection.vertex_weight: expected finite values in [0, 1] of shape "
                                 f"({m.vertex_count},), got shape {weight.shape}")
            weight = weight.copy()
        if bodies is not None:
            selected = np.zeros(m.body_count, bool)
            for i in bodies:
                if not (0 <= int(i) < m.body_count):
                    raise ValueError(f"VolumeProjection.bodies: index {i} is not in [0, {m.body_count})")
                selected[int(i)] = True
            weight[~selected[m.host_vertex_body]] = 0.0
        self.host_vertex_weight = weight
        self.vertex_weight.from_numpy(backend.to_real(weight))

    def project(self, control: Control, constraints, x, v, dt: float, *, correct_volume: bool) -> int:
        """Project the velocity field ``v`` (updated in place) at positions ``x`` (Taichi vector fields of the
        arena) under the solver's vertex ``constraints`` (:class:`fem.solver.VertexConstraints`); returns the
        CR iterations (max over bodies). correct_volume: aim at the rest volume (position update) instead of
        a divergence-free field."""
        m = self.model
        vk.prepare(m, control, constraints, self, x, v, float(dt), self.recovery_rate, int(correct_volume),
                   self.tolerance, self._floor)
        if vk.count_active(m, self) == 0:
            return 0
        iterations = self.max_iterations
        for iteration in range(1, self.max_iterations + 1):
            vk.apply_z(m, constraints, self)
            vk.iterate(m, self)
            if iteration % CHECK_EVERY == 0 and vk.count_active(m, self) == 0:
                iterations = iteration
                break
        vk.finish(m, constraints, self, v)
        return iterations

    def project_state(self, state: State, control: Control, dt: float, *, correct_volume: bool) -> int:
        """:meth:`project` of ``state.v`` at ``state.x`` with only the pins of ``control`` as constraints."""
        from . import contact_kernels as ck
        from .solver import VertexConstraints

        if self._constraints is None:
            self._constraints = VertexConstraints(self.model.vertex_count)
        ck.load_pins(self.model, control, self._constraints)
        return self.project(control, self._constraints, state.x, state.v, dt, correct_volume=correct_volume)

    def nodal_volumes(self, state: State, control: Control) -> tuple[np.ndarray, np.ndarray]:
        """Current and rest nodal volumes [m^3], each shape (vertex_count,), at ``state.x``."""
        vk.nodal_volumes(self.model, control, self, state.x)
        return (self.vertex_volume.to_numpy().astype(np.float64),
                self.vertex_rest_volume.to_numpy().astype(np.float64))
