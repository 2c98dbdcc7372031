"""Float64 numpy twin of the Taichi step (:mod:`fem.solver`), vectorised over tets.

It is the test oracle for every kernel and the numpy contender of ``bench/fem_step.py``. It computes the same
mathematics independently: numpy's SVD with the signed convention (:func:`fem.svd.signed_svd`), the numpy
materials of :mod:`fem.materials`, scatter-add of corner forces, and a per-body preconditioned CG in the mass
inner product for the damping systems, and optionally the nodal volume projection
(:mod:`fem.volume_reference`). No Taichi import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .materials import Material
from .mesh import TetMesh
from .svd import first_piola_from_principal, signed_svd
from .volume_reference import project_velocities


@dataclass
class ReferenceVolume:
    """Settings of the nodal volume projection in :meth:`ReferenceArena.step` (as :class:`fem.volume.VolumeProjection`).

    vertex_weight: (vertex_count,) in [0, 1]; recovery_rate [1/s]; tolerance and max_iterations of the CR.
    """

    vertex_weight: np.ndarray
    recovery_rate: float = 10.0
    tolerance: float = 1e-3
    max_iterations: int = 100


@dataclass
class ReferenceBody:
    mesh: TetMesh
    material: Material
    damping: float = 0.0
    damping_model: str = "diagonal"


class ReferenceArena:
    """Concatenated bodies, in the same order and packing as :class:`fem.Model`.

    dtype: float64 (the oracle) or float32 (for benchmarking the numpy contender in single precision).
    """

    def __init__(self, bodies: list[ReferenceBody], *, gravity=(0.0, -9.81, 0.0), dtype=np.float64):
        self.bodies = bodies
        self.dtype = np.dtype(dtype)
        self.gravity = np.asarray(gravity, np.float64)
        vs, ts = [0], [0]
        for b in bodies:
            vs.append(vs[-1] + b.mesh.vertex_count)
            ts.append(ts[-1] + b.mesh.tet_count)
        self.vertex_ranges = [slice(vs[i], vs[i + 1]) for i in range(len(bodies))]
        self.tet_ranges = [slice(ts[i], ts[i + 1]) for i in range(len(bodies))]
        self.vertex_count, self.tet_count = vs[-1], ts[-1]
        cast = lambda a: np.ascontiguousarray(a, dtype=self.dtype)  # noqa: E731
        self.tets = np.concatenate([b.mesh.tets + vs[i] for i, b in enumerate(bodies)]).astype(np.int64)
        self.rest_inverse = cast(np.concatenate([b.mesh.rest_inverse for b in bodies]))
        self.rest_volume = cast(np.concatenate([b.mesh.rest_volumes for b in bodies]))
        self.mass = cast(np.concatenate([b.mesh.vertex_masses(b.material.density) for b in bodies]))
        self.rest_positions = cast(np.concatenate([b.mesh.vertices for b in bodies]))
        self.pinned = np.zeros(self.vertex_count, bool)
        self.pin_velocity = np.zeros((self.vertex_count, 3), self.dtype)
        self.body_acceleration = np.zeros((len(bodies), 3), self.dtype)
        self.rest_stretch_inverse = np.broadcast_to(np.eye(3, dtype=self.dtype), (self.tet_count, 3, 3)).copy()
        self.target_position = np.zeros((self.vertex_count, 3), self.dtype)
        self.target_velocity = np.zeros((self.vertex_count, 3), self.dtype)
        self.target_stiffness = np.zeros(self.vertex_count, self.dtype)  # [1/s^2] per unit mass
        self.target_damping = np.zeros(self.vertex_count, self.dtype)  # [1/s] per unit mass

    # -- forces ---------------------------------------------------------------------------------------------

    def _b_matrix(self):
        return self.rest_inverse @ self.rest_stretch_inverse

    def _volumes(self):
        return self.rest_volume / np.linalg.det(self.rest_stretch_inverse)

    def _edge_matrices(self, x):
        p = x[self.tets]
        return np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)

    def _scatter(self, G):
        """Corner forces from G (T,3,3) (columns = nodes 1..3) summed onto vertices."""
        corner = np.concatenate([-G.sum(axis=2)[:, None, :], np.transpose(G, (0, 2, 1))], axis=1)  # (T,4,3)
        out = np.zeros((self.vertex_count, 3), self.dtype)
        for k in range(3):
            out[:, k] = np.bincount(self.tets.ravel(), weights=corner[:, :, k].ravel(),
                                    minlength=self.vertex_count)
        return out

    def deformation(self, x):
        """F, U, sigma, V per tet at positions x (vertex_count, 3)."""
        F = self._edge_matrices(x) @ self._b_matrix()
        U, sigma, V = signed_svd(F.astype(np.float64))
        return F, U.astype(self.dtype), sigma.astype(self.dtype), V.astype(self.dtype)

    def elastic_forces(self, x):
        """Nodal elastic forces [N] (vertex_count, 3) and the (F, U, V) that damping reuses."""
        F, U, sigma, V = self.deformation(x)
        p_hat = np.empty_like(sigma)
        for b, ts in zip(self.bodies, self.tet_ranges):
            p_hat[ts] = b.material.principal_stress(sigma[ts].astype(np.float64))
        P = first_piola_from_principal(U, p_hat.astype(self.dtype), V)
        B = self._b_matrix()
        G = -self._volumes()[:, None, None] * P @ np.transpose(B, (0, 2, 1))
        return self._scatter(G), (F, U, V)

    def tet_energies(self, x):
        _, _, sigma, _ = self.deformation(x)
        e = np.empty(self.tet_count)
        for b, ts in zip(self.bodies, self.tet_ranges):
            e[ts] = b.material.energy_density(sigma[ts].astype(np.float64))
        return e * self._volumes()

    def damping_forces(self, w, frames):
        """D(x) w [N] for velocities w (vertex_count, 3), frames = (F, U, V) from elastic_forces."""
        F, U, V = frames
        B = self._b_matrix()
        f_dot = self._edge_matrices(w) @ B
        P = np.zeros_like(f_dot)
        eye = np.eye(3, dtype=self.dtype)
        for b, ts in zip(self.bodies, self.tet_ranges):
            if b.damping <= 0.0:
                continue
            beta, alpha = b.damping * b.material.mu, b.damping * b.material.lam
            if b.damping_model == "diagonal":
                r = np.transpose(U[ts], (0, 2, 1)) @ f_dot[ts] @ V[ts]
                e = 0.5 * (r + np.transpose(r, (0, 2, 1)))
                s = 2 * beta * e + alpha * np.trace(e, axis1=1, axis2=2)[:, None, None] * eye
                P[ts] = U[ts] @ s @ np.transpose(V[ts], (0, 2, 1))
            else:
                r = np.transpose(F[ts], (0, 2, 1)) @ f_dot[ts]
                e = 0.5 * (r + np.transpose(r, (0, 2, 1)))
                P[ts] = F[ts] @ (2 * beta * e + alpha * np.trace(e, axis1=1, axis2=2)[:, None, None] * eye)
        G = -self._volumes()[:, None, None] * P @ np.transpose(B, (0, 2, 1))
        return self._scatter(G)

    # -- the step -------------------------------------------------------------------------------------------

    def _external(self):
        acc = np.repeat(self.body_acceleration, [r.stop - r.start for r in self.vertex_ranges], axis=0)
        return self.mass[:, None] * (self.gravity.astype(self.dtype) + acc)

    def solve_damping(self, frames, rhs, guess, h, *, tolerance=1e-6, max_iterations=200):
        """Per-body PCG for (M - h D) w = rhs with pinned vertices held at their velocity."""
        w = guess.copy()
        w[self.pinned] = self.pin_velocity[self.pinned]
        m = self.mass[:, None]
        free = ~self.pinned[:, None]

        def apply(p):
            return (m * p - h * self.damping_forces(p, frames)) * free

        r = (rhs - apply(w)) * free
        z = r / m
        p = z.copy()
        iterations = 0
        floor = 64.0 * np.finfo(self.dtype).eps
        for vs in self.vertex_ranges:
            rz = np.sum(r[vs] * z[vs])
            threshold = max(tolerance ** 2 * rz, floor ** 2 * np.sum(rhs[vs] * rhs[vs] / m[vs]))
            it = 0
            while rz > threshold and it < max_iterations:
                pb = np.zeros_like(p)
                pb[vs] = p[vs]
                ap = apply(pb)[vs]
                alpha = rz / np.sum(p[vs] * ap)
                w[vs] += alpha * p[vs]
                r[vs] -= alpha * ap
                z[vs] = r[vs] / m[vs]
                rz_new = np.sum(r[vs] * z[vs])
                p[vs] = z[vs] + (rz_new / rz) * p[vs]
                rz = rz_new
                it += 1
            iterations = max(iterations, it)
        return w, iterations

    def _project_volume(self, volume: "ReferenceVolume", x, v, dt, correct_volume):
        held = self.pinned | (self.target_stiffness > 0.0)
        v_new, _ = project_velocities(
            x, v, tets=self.tets, mass=self.mass, rest_tet_volume=self._volumes(), body_ranges=self.vertex_ranges,
            vertex_weight=volume.vertex_weight, dt=dt, correct_volume=correct_volume,
            recovery_rate=volume.recovery_rate, kind=held.astype(np.int32), tolerance=volume.tolerance,
            max_iterations=volume.max_iterations)
        return v_new

    def step(self, x, v, dt, *, tolerance=1e-6, max_iterations=200, volume: "ReferenceVolume | None" = None):
        """One substep of :class:`fem.solver.Solver` (fem-anchors 2.1, velocity update at x^{n+1}); returns (x_new, v_new).

        volume: the nodal volume projection (:mod:`fem.volume_reference`) on v^{n+1/2} at x^n and on v^{n+1}
        at x^{n+1}, with pinned and target-spring vertices held, as :class:`fem.solver.Solver` does it.
        """
        h = 0.5 * dt
        f, frames = self.elastic_forces(x)
        rhs = self.mass[:, None] * v + h * (f + self._external())
        w, _ = self.solve_damping(frames, rhs, rhs / self.mass[:, None], h, tolerance=tolerance, max_iterations=max_iterations)
        if volume is not None:
            w = self._project_volume(volume, x, w, dt, True)
        x_new = x + dt * w
        f, frames = self.elastic_forces(x_new)
        rhs = self.mass[:, None] * w + h * (f + self._external() + self.damping_forces(v - w, frames))
        v_new, _ = self.solve_damping(frames, rhs, rhs / self.mass[:, None], h, tolerance=tolerance, max_iterations=max_iterations)
        v_new[self.pinned] = self.pin_velocity[self.pinned]
        if volume is not None:
            v_new = self._project_volume(volume, x_new, v_new, dt, False)
        # Target springs, backward Euler per vertex split after the step (unpinned vertices only).
        k, c = self.target_stiffness[:, None], self.target_damping[:, None]
        force = k * (x_new - self.target_position) + c * (v_new - self.target_velocity)
        delta = np.where(self.pinned[:, None], 0.0, -dt * force / (1.0 + dt * c + dt * dt * k))
        return x_new + dt * delta, v_new + delta
