"""The time step: explicit elasticity, implicit damping (Bridson, Marino, Fedkiw 2003; Irving et al. 2004).

One substep of size dt from (x^n, v^n), as in PhysBAM's NEWMARK_EVOLUTION (fem-anchors.md sec. 2.1):

1. position update: SVDs at x^n; solve (M - dt/2 D(x^n)) v^{n+1/2} = M v^n + dt/2 f(x^n) by CG;
   x^{n+1} = x^n + dt v^{n+1/2};
2. velocity update: SVDs at x^{n+1}; solve
   (M - dt/2 D(x^{n+1})) v^{n+1} = M v^{n+1/2} + dt/2 f(x^{n+1}) + dt/2 D(x^{n+1}) (v^n - v^{n+1/2});
3. target springs (Control), split after the step: backward Euler per vertex in closed form.

Step 2 departs from PhysBAM, which evaluates the velocity update at the midpoint and sets
v^{n+1} = 2 v' - v^n. Both are the same scheme whenever forces are linear in x (velocity Verlet with
trapezoidal damping), but here each velocity change is an internal force at the configuration it is
evaluated at, so angular momentum is conserved to round-off instead of drifting as O(dt^2)
(docs/decisions.md).

With a :class:`fem.volume.VolumeProjection` (``volume=``), v^{n+1/2} is projected toward the rest nodal
volumes before x^{n+1} is formed (after the contacts, so it respects them), and v^{n+1} is made
divergence-free at x^{n+1} (Irving, Schroeder, Fedkiw 2007; fem-anchors.md 2.1 steps 3 and 7).

f is elastic plus gravity plus each body's external acceleration; D is the damping operator of
:mod:`fem.force_kernels`. Pinned vertices move with their prescribed velocity. After every substep a
finite-check raises :class:`SimulationError` naming the body and the step, before anything non-finite can be
written out. :meth:`Solver.advance` picks the substep count from the CFL limit (P-wave speed over the
smallest rest altitude, hardening tangent included) and a strain-rate limit.
"""

from __future__ import annotations

import math
import time

import numpy as np
import taichi as ti

from . import backend
from . import contact_kernels as ck
from . import force_kernels as fk
from . import solver_kernels as sk
from .model import Control, Model, State
from .step_loops import StepLoops


class SimulationError(RuntimeError):
    """The state became non-finite; the message names the bodies and the step."""


@backend.kernel_object
class VertexConstraints:
    """Per-vertex velocity constraints of the current substep (solver scratch; :mod:`fem.contact_kernels`).

    Colliders fill contacts through ``detect``: for a vertex with ``kind == 0`` they may set kind 2, the
    outward unit ``normal``, the prescribed normal velocity as the vector ``velocity`` (normal * speed [m/s]),
    the Coulomb ``friction`` coefficient and the touched surface's ``surface_velocity`` [m/s].

    ``stuck`` (vertex_count,) i32 outlives the substep: 1 where the vertex ended the last position update
    sticking (``contact == 2``), the prediction of :func:`fem.contact_kernels.predict_sticking`; 2 where it
    ended slipping (``contact == 3``), which keeps it from being held again until well inside the cone.
    """

    def __init__(self, vertex_count: int):
        self.kind = ti.field(ti.i32, vertex_count)
        self.normal = ti.Vector.field(3, float, vertex_count)
        self.velocity = ti.Vector.field(3, float, vertex_count)
        self.friction = ti.field(float, vertex_count)
        self.surface_velocity = ti.Vector.field(3, float, vertex_count)
        self.impulse = ti.field(float, vertex_count)
        self.contact = ti.field(ti.i32, vertex_count)
        self.stuck = ti.field(ti.i32, vertex_count)


@backend.kernel_object
class DampingScratch:
    """The damping solves' scratch (solver-owned; :mod:`fem.solver_kernels`), one object so a CG iteration
    is one launch with few arguments.

    Per tet: ``tet_u``, ``tet_v`` (tet_count, 3, 3), the damping frames of the last elastic pass (U and V of
    the SVD for diagonal damping, F in ``tet_u`` for Green damping); ``tet_force`` (tet_count, 4, 3) [N],
    corner forces. Per vertex (vertex_count, 3): ``rhs``, the solution ``w`` [m/s], the residual ``r``, the
    preconditioned residual ``z`` (:mod:`fem.preconditioner`), the direction ``p`` and ``ap`` = A p; per
    vertex (vertex_count,): the isotropic diagonal preconditioner of the solve ``jacobi`` [1/kg], ``vertex_term``;
    ``vertex_terms`` (vertex_count, 7) and ``vertex_gram_terms`` (vertex_count, 12), the terms of the
    fixed-order sums, and ``chunk_terms``, ``chunk_gram_terms`` the vector ones' sums per chunk. Per body:
    ``body_rz``, ``body_threshold``, ``body_alpha``, ``body_active``; for the preconditioner the centre of
    mass ``body_center`` [m], the inverse inertia tensor about it ``body_inertia_inverse`` [1/(kg m^2)],
    the residual's rigid-mode components ``body_rigid_residual`` (6,) and the rigid motion
    ``body_rigid_motion`` (6,) of the last preconditioner application, and ``body_gram`` (12,), the sums
    over the body of the inertia tensor's 6 entries and of T^T M s at the start of a solve. ``share_position``,
    ``share_velocity`` (vertex_count, 3) [m/s]: the damping's share w - M^-1 rhs of the last substep's first
    position solve and of its velocity solve, their warm starts (zero: a cold start).
    """

    def __init__(self, vertex_count: int, tet_count: int, body_count: int, chunk_count: int):
        V, T, B, C = vertex_count, tet_count, body_count, chunk_count
        self.tet_u = ti.Matrix.field(3, 3, float, T)
        self.tet_v = ti.Matrix.field(3, 3, float, T)
        self.tet_force = ti.Vector.field(3, float, (T, 4))
        self.rhs, self.w, self.r, self.z, self.p, self.ap = (ti.Vector.field(3, float, V) for _ in range(6))
        self.jacobi = ti.field(float, V)
        self.vertex_term = ti.field(float, V)
        self.vertex_terms = ti.Vector.field(7, float, V)
        self.vertex_gram_terms = ti.Vector.field(12, float, V)
        self.chunk_terms = ti.Vector.field(7, float, C)
        self.chunk_gram_terms = ti.Vector.field(12, float, C)
        self.body_rz = ti.field(float, B)
        self.body_threshold = ti.field(float, B)
        self.body_alpha = ti.field(float, B)
        self.body_active = ti.field(ti.i32, B)
        self.body_gram = ti.Vector.field(12, float, B)
        self.body_center = ti.Vector.field(3, float, B)
        self.body_inertia_inverse = ti.Matrix.field(3, 3, float, B)
        self.body_rigid_residual = ti.Vector.field(6, float, B)
        self.body_rigid_motion = ti.Vector.field(6, float, B)
        self.share_position = ti.Vector.field(3, float, V)
        self.share_velocity = ti.Vector.field(3, float, V)


class Solver:
    """Steps every body of a :class:`Model` together.

    gravity: acceleration [m/s^2], shape (3,) (y is up by default). cfl: fraction of the explicit stability
    limit used by :meth:`advance`. max_strain_per_step: largest |F_dot| dt allowed per substep.
    cg_tolerance: reduction of the residual (preconditioned norm) from its initial value at which each body's
    damping CG stops (or at the round-off floor of the right-hand side). cg_max_iterations: hard cap per
    solve. volume: a :class:`fem.volume.VolumeProjection` of the same model for nodal volume conservation
    (Irving 2007), or None.
    """

    def __init__(self, model: Model, *, gravity=(0.0, -9.81, 0.0), cfl: float = 0.5,
                 max_strain_per_step: float = 0.1, cg_tolerance: float = 1e-4, cg_max_iterations: int = 200,
                 volume=None):
        if not (0.0 < cfl <= 0.9):
            # Model.cfl_dt (altitude over P-wave speed) overestimates the true explicit limit 2 / omega_max
            # by up to ~10% on Kuhn meshes (measured), so cfl = 1 can be unstable.
            raise ValueError(f"Solver cfl: expected 0 < cfl <= 0.9, got {cfl}")
        if not (max_strain_per_step > 0.0):
            raise ValueError(f"Solver max_strain_per_step: expected > 0, got {max_strain_per_step}")
        if not (0.0 < cg_tolerance < 1.0) or cg_max_iterations < 1:
            raise ValueError("Solver: cg_tolerance must be in (0, 1) and cg_max_iterations >= 1")
        if volume is not None and getattr(volume, "model", None) is not model:
            raise ValueError("Solver volume: expected a fem.volume.VolumeProjection built for this model")
        self.model = model
        self.volume = volume
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.cfl = float(cfl)
        self.max_strain_per_step = float(max_strain_per_step)
        self.cg_tolerance = float(cg_tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        self.step_count = 0
        self._cg_floor = 64.0 * float(np.finfo(np.float64 if backend.config().precision == "f64"
                                                 else np.float32).eps)
        #: CG iterations of the last position and velocity solves (max over bodies).
        self.last_cg_iterations = (0, 0)
        V, T, B, C = model.vertex_count, model.tet_count, model.body_count, model.chunk_count
        cg = self._cg = DampingScratch(V, T, B, C)
        self._tet_u, self._tet_v, self._tet_force = cg.tet_u, cg.tet_v, cg.tet_force
        self._w = cg.w
        self._vertex_term = cg.vertex_term
        self._chunk_flag = ti.field(ti.i32, C)
        self._tet_energy = ti.field(float, T)
        self._force = ti.Vector.field(3, float, V)
        self._x_new = ti.Vector.field(3, float, V)
        self._constraints = VertexConstraints(V)
        #: Vertices in contact during the last substep (after friction released the contacts that pull).
        self.contact_count = 0
        #: Of those, the contacts the explicit kick's prediction missed and the solved velocities found (each
        #: makes the position solve run again), and how many times the last substep's position solve ran
        #: again (for such contacts, then for friction's sticking and released vertices).
        self.last_missed_contacts = 0
        self.last_position_resolves = 0
        #: Contacts the last step held from the start as predicted to stick (:func:`fem.contact_kernels.predict_sticking`).
        self.last_held_contacts = 0
        #: agree(flag) -> bool: the decision of every arena stepping with this one (default: this arena's own).
        #: A shot across MPI ranks sets it to an any-reduction over the ranks, so the contact branches, which
        #: re-solve every body, run in every rank's arena exactly when they run in the one-process arena.
        self.agree = bool
        #: How the steps run their loops (:class:`fem.step_loops.StepLoops`: timed both ways along the run
        #: where the Model's loops are "auto" and not all serial).
        self.step_loops = StepLoops(model)
        self._serial_step = bool(self.step_loops.next_serial())
        #: (id, version) of the State the last step ended in: the damping shares warm-start a step only from
        #: it (:meth:`damping_shares`).
        self._warm_state = None

    # -- public API ---------------------------------------------------------------------------------------

    def step(self, state_in: State, state_out: State, control: Control, dt: float, *, colliders=(),
             targets: bool = True) -> None:
        """Advance one substep of ``dt`` [s] from ``state_in`` into ``state_out`` (may be the same object).

        colliders: objects with ``detect(model, constraints, x, w, dt, again=False)`` that mark the free
        vertices whose predicted positions x + dt w reach them (:class:`VertexConstraints`), e.g.
        :class:`collision.ColliderPlane`; called on the explicit kick, then ``again`` on the first position
        solve's solution. The solver enforces the contacts and friction. targets: apply the
        target springs at the end of the step; False leaves them to :meth:`apply_targets`, for callers that
        place the targets from the stepped state (the crowd rigid layer).
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"Solver.step: dt must be finite and > 0, got {dt}")
        h = 0.5 * dt
        g = tuple(float(c) for c in self.gravity)
        cons = self._constraints
        loops = self.step_loops
        self._serial_step = loops.next_serial()
        started = time.perf_counter()
        if self._warm_state != (id(state_in), state_in.version):
            self.reset_damping_shares()  # another trajectory: cold starts
        # The step's kernels run over the Model, or over its all-serial view where this step runs serially.
        m = loops.serial_model if self._serial_step else self.model
        ck.load_pins(m, control, cons)
        # Position update at x^n; contacts enter the damping solve as constraints, then friction (fem-anchors
        # 2.1 step 4).
        self._elastic(control, state_in.x, m)
        sk.half_step_rhs(m, control, state_in.v, self._force, *g, h, self._cg)
        # Initial guess: the explicit kick M^-1 rhs (half_step_rhs leaves it in w) plus the damping's share of
        # the last substep's position solve, less its rigid motion. The kick's residual h D M^-1 rhs is the
        # damping's alone: no net force or torque, and the preconditioner (fem.preconditioner) keeps it so, so
        # momentum and angular momentum are exact however early CG stops; and what CG leaves unresolved is a
        # share of the damping only, not of the elastic and gravity kick (a free fall is exact). The share
        # without its rigid motion keeps all of that and starts nearer the solution.
        # Contacts are found first on the positions the kick predicts, so the first solve already holds them,
        # then again on its solution: only contacts the kick missed make the position solve run again
        # (docs/decisions.md, "contacts predicted from the kick").
        # Each detect marks free vertices only, so the marks add up to the contacts without a count.
        # A contact found again that ended the last position update sticking enters the solve held, checked
        # against the friction cone after it (docs/decisions.md, "sticking predicted").
        predicted = missed = held = 0
        for collider in colliders:
            predicted += collider.detect(m, cons, state_in.x, self._w, dt)
        if predicted:
            held = ck.predict_sticking(m, cons)
        it_pos = self._solve_damping(control, self._w, h, self._cg.share_position)
        for collider in colliders:
            missed += collider.detect(m, cons, state_in.x, self._w, dt, again=True)
        contacts = predicted + missed
        # The contact branches re-solve every body of the arena, so whether they run must not depend on
        # which bodies share the arena: arenas stepping together (MPI ranks) agree through self.agree.
        in_contact = self.agree(contacts > 0)
        resolves = 0
        if self.agree(missed > 0):
            it_pos += self._solve_damping(control, self._w, h)
            resolves += 1
        if in_contact:
            # Friction, and the contacts whose impulse pulls released: the solve runs again if any vertex
            # stuck or was released.
            if self.agree(bool(sk.position_friction(m, control, cons, self._cg, h))):
                it_pos += self._solve_damping(control, self._w, h)
                resolves += 1
                # The re-solve left the sliding contacts' tangential velocity free: their kinetic friction again.
                ck.sliding_friction(m, cons, self._w)
            contacts = ck.count_contacts(m, cons)
        it_vol_pos = it_vol_vel = 0
        if self.volume is not None:
            it_vol_pos = self.volume.project(control, cons, state_in.x, self._w, dt, correct_volume=True)
        sk.advance_positions(m, cons, state_in.x, self._w, dt, self._x_new)
        # Velocity update at x^{n+1}: a second half kick from v^{n+1/2}, with the damping of the whole step
        # trapezoidal (the D (v^n - v^{n+1/2}) term of the right-hand side).
        x1 = self._x_new
        self._elastic(control, x1, m)
        # Initial guess: the explicit kick M^-1 rhs (both in one launch) and the last velocity solve's share, as
        # for the position solve.
        sk.velocity_rhs(m, control, state_in.v, self._force, *g, h, self._cg)
        if in_contact:
            ck.velocity_constraints(m, control, cons)
        it_vel = self._solve_damping(control, self._w, h, self._cg.share_velocity)
        if in_contact:
            sk.velocity_friction(m, control, cons, self._cg, h)
        if self.volume is not None:
            it_vol_vel = self.volume.project(control, cons, self._x_new, self._w, dt, correct_volume=False)
            self.volume.last_iterations = (it_vol_pos, it_vol_vel)
        # The copy out, the target springs and the finiteness check, one launch.
        bad = sk.finish_step(m, control, self._x_new, self._w, state_out.x, state_out.v, dt,
                             bool(targets and control.has_targets), self._vertex_term, self._chunk_flag)
        self.contact_count = int(contacts)
        self.last_missed_contacts = int(missed)
        self.last_position_resolves = resolves
        self.last_held_contacts = int(held)
        self.step_count += 1
        self._warm_state = (id(state_out), state_out.version)
        self.last_cg_iterations = (it_pos, it_vel)
        if loops.measured:
            loops.record(self._serial_step, time.perf_counter() - started, it_pos + it_vel)
        if bad:
            self._raise_non_finite()

    def damping_shares(self) -> np.ndarray:
        """The warm starts of the next step's damping solves [m/s], shape (2, vertex_count, 3) float64: the
        damping's share w - M^-1 rhs of the last step's first position solve and of its velocity solve (zero
        after :meth:`reset_damping_shares`). A step from the State the last one ended in starts its solves
        from the explicit kick plus these (less their rigid motion); from any other State, or one set since,
        cold. They are part of what a re-sim must restore to repeat a run's bits
        (:meth:`set_damping_shares`)."""
        cg = self._cg
        return np.stack([cg.share_position.to_numpy(), cg.share_velocity.to_numpy()]).astype(np.float64)

    def stuck_contacts(self) -> np.ndarray:
        """Per vertex (vertex_count,) uint8: 1 where it ended the last step's position update sticking to a
        collider, which the next step from the State that step ended in predicts to stick again
        (:func:`fem.contact_kernels.predict_sticking`), 2 where it ended slipping (held again only well inside
        the friction cone), else 0; like :meth:`damping_shares`, part of what a re-sim must restore to repeat a run's
        bits."""
        return self._constraints.stuck.to_numpy().astype(np.uint8)

    def set_damping_shares(self, state: State, shares: np.ndarray, stuck_contacts=None) -> None:
        """Restore :meth:`damping_shares` ``shares`` (2, vertex_count, 3) and :meth:`stuck_contacts`
        (vertex_count,) of 0, 1 or 2 (bools are 0 and 1; None: none) for a step from ``state``, as it is now (a
        checkpoint's state, restored first)."""
        shares = np.asarray(shares, dtype=np.float64)
        V = self.model.vertex_count
        if shares.shape != (2, V, 3) or not np.isfinite(shares).all():
            raise ValueError(f"Solver.set_damping_shares: expected finite values of shape (2, {V}, 3), got "
                             f"shape {shares.shape}")
        stuck = np.zeros(V, np.uint8) if stuck_contacts is None else np.asarray(stuck_contacts)
        if stuck.shape != (V,) or not np.isin(stuck, (0, 1, 2)).all():
            raise ValueError(f"Solver.set_damping_shares: stuck_contacts: expected {V} values of 0, 1 or 2 (one "
                             f"per vertex), got shape {stuck.shape}")
        self._cg.share_position.from_numpy(backend.to_real(shares[0]))
        self._cg.share_velocity.from_numpy(backend.to_real(shares[1]))
        self._constraints.stuck.from_numpy(stuck.astype(np.int32))
        self._warm_state = (id(state), state.version)

    def reset_damping_shares(self) -> None:
        """Cold starts for the next step's damping solves (the explicit kick alone), and no contact predicted
        to stick."""
        self._cg.share_position.fill(0.0)
        self._cg.share_velocity.fill(0.0)
        self._constraints.stuck.fill(0)
        self._warm_state = None

    def apply_targets(self, state: State, control: Control, dt: float) -> None:
        """The target-spring pass of a substep of ``dt`` [s] on ``state`` in place (backward Euler per vertex,
        the same as :meth:`step` does at its end), for steps taken with ``targets=False``."""
        if control.has_targets:
            sk.target_springs(self.model, control, state.x, state.v, dt)
            self.check_finite(state)

    def stable_dt(self, state: State, control: Control) -> float:
        """Largest substep [s] allowed now: cfl * CFL limit, and the strain-rate limit."""
        return self.stable_dt_of(*self.stable_dt_terms(state, control))

    def stable_dt_terms(self, state: State, control: Control) -> tuple[float, float]:
        """(the arena's CFL limit [s], its largest strain rate now [1/s]): what :meth:`stable_dt` is made of.
        Several arenas stepping together (a shot across MPI ranks) take the min of the limits and the max of
        the rates, both exact, and get the one arena's substep from :meth:`stable_dt_of`."""
        return float(self.model.cfl_dt), float(fk.max_strain_rate(self.model, control, state.v))

    def stable_dt_of(self, cfl_limit: float, rate: float) -> float:
        """The substep [s] for a CFL limit [s] and a strain rate [1/s] (see :meth:`stable_dt_terms`)."""
        dt = self.cfl * cfl_limit
        if rate > 0.0:
            dt = min(dt, self.max_strain_per_step / rate)
        return dt

    def advance(self, state: State, control: Control, duration: float, *, colliders=()) -> int:
        """Advance ``state`` in place by ``duration`` [s] in equal substeps; returns the substep count.

        The count is chosen once from :meth:`stable_dt` at the start, so a given state and duration always
        take the same substeps (reproducible re-sims).
        """
        if not (duration > 0.0 and math.isfinite(duration)):
            raise ValueError(f"Solver.advance: duration must be finite and > 0, got {duration}")
        substeps = max(1, math.ceil(duration / self.stable_dt(state, control) - 1e-9))
        dt = duration / substeps
        for _ in range(substeps):
            self.step(state, state, control, dt, colliders=colliders)
        return substeps

    def forces(self, state: State, control: Control) -> np.ndarray:
        """Elastic nodal forces [N] at ``state.x``, shape (vertex_count, 3)."""
        self._elastic(control, state.x, self.model)
        return self._force.to_numpy().astype(np.float64)

    def tet_corner_forces(self, state: State, control: Control) -> np.ndarray:
        """Elastic force of every tet on each of its 4 corners [N], shape (tet_count, 4, 3)."""
        self._elastic(control, state.x, self.model)
        return fk.elastic_corner_forces(self.model, self._tet_force)

    def damping_forces(self, state: State, control: Control) -> np.ndarray:
        """Damping forces D(x) v [N] at ``state``, shape (vertex_count, 3)."""
        self._elastic(control, state.x, self.model)
        fk.damping_tet_forces(self.model, control, state.v, self._tet_u, self._tet_v, self._tet_force)
        fk.gather_vertex_forces(self.model, self._tet_force, self._force)
        return self._force.to_numpy().astype(np.float64)

    def tet_energies(self, state: State, control: Control) -> np.ndarray:
        """Elastic energy per tet [J], shape (tet_count,)."""
        fk.tet_energies(self.model, control, state.x, self._tet_energy)
        return self._tet_energy.to_numpy().astype(np.float64)

    def body_energies(self, state: State, control: Control) -> dict[str, np.ndarray]:
        """Per body: elastic, kinetic and gravitational energy [J], each shape (body_count,).

        Summed on the host in a fixed order, so reproducible.
        """
        m = self.model
        tet_e = self.tet_energies(state, control)
        x, v = state.positions(), state.velocities()
        kinetic = 0.5 * m.host_mass * (v * v).sum(axis=1)
        potential = -m.host_mass * (x @ self.gravity)
        out = {"elastic": np.zeros(m.body_count), "kinetic": np.zeros(m.body_count),
               "gravity": np.zeros(m.body_count)}
        for i, b in enumerate(m.bodies):
            vs = slice(b.vertex_start, b.vertex_start + b.vertex_count)
            out["elastic"][i] = tet_e[b.tet_start:b.tet_start + b.tet_count].sum()
            out["kinetic"][i] = kinetic[vs].sum()
            out["gravity"][i] = potential[vs].sum()
        return out

    def check_finite(self, state: State) -> None:
        """Raise :class:`SimulationError` if any body has a non-finite position or velocity."""
        if sk.count_non_finite(self.model, state.x, state.v, self._vertex_term, self._chunk_flag) != 0:
            self._raise_non_finite()

    def _raise_non_finite(self) -> None:
        """The :class:`SimulationError` naming the bodies that ``self._chunk_flag`` flags."""
        chunk_body = np.searchsorted(self.model.host_body_vertex_start, self.model.host_chunk_start, side="right") - 1
        bad = np.unique(chunk_body[self._chunk_flag.to_numpy() != 0])
        names = ", ".join(repr(self.model.bodies[i].name) for i in bad)
        raise SimulationError(f"non-finite positions or velocities in body {names} after step "
                              f"{self.step_count}; the state was not written out")

    # -- internals ----------------------------------------------------------------------------------------

    def _elastic(self, control: Control, x, model) -> None:
        self._x_elastic = x  # the damping solves linearise here (their frames, the preconditioner's modes)
        fk.elastic_vertex_forces(model, control, x, self._tet_u, self._tet_v, self._tet_force, self._force)

    def _solve_damping(self, control: Control, guess, h: float, share=None) -> int:
        """Solve (M - h D(x)) w = rhs into self._w under the current constraints, per body, at the positions x
        of the last elastic pass (whose damping frames the products read); returns the iteration count. With
        ``share`` (a substep's first position or velocity solve), ``guess`` is the explicit kick and the solve
        starts warm from the share, then keeps its own share there (:func:`fem.solver_kernels._cg_start`);
        without, from ``guess``. Runs as this step's ``_serial_step`` says (:attr:`step_loops`)."""
        cons, cg, x = self._constraints, self._cg, self._x_elastic
        warm = share is not None
        share = cg.share_position if share is None else share
        if self._serial_step:
            # The whole solve is one launch, every loop on the calling thread (where its iterations cost less
            # than a launch and the hand-offs to the worker threads would).
            return int(sk.cg_solve(self.step_loops.serial_model, control, cons, guess, x, cg, h,
                                   self.cg_tolerance, self._cg_floor, self.cg_max_iterations, share, warm))
        return self._solve_per_iteration(control, guess, h, share, warm)

    def _solve_per_iteration(self, control: Control, guess, h: float, share, warm: bool) -> int:
        """:meth:`_solve_damping` with the Model's loops, a launch per CG iteration."""
        m, cons, cg, x = self.model, self._constraints, self._cg, self._x_elastic
        iterations = 0
        if sk.cg_begin(m, control, cons, guess, x, cg, h, self.cg_tolerance, self._cg_floor, share, warm) != 0:
            iterations = self.cg_max_iterations
            for iteration in range(1, self.cg_max_iterations + 1):
                if sk.cg_iteration(m, control, cons, x, cg, h) == 0:
                    iterations = iteration
                    break
        if warm:
            sk.keep_share(m, cg, share)
        return iterations
