"""The rigid layer: where the animation goes when the simulation decides a character's global motion.

WALL-E crowd mode ("the position, orientation, and momentum of the animation were continuously adjusted to
match the simulation before targeting forces were applied"), research notes crowd-fcl.md sec. 3. Per
character, every substep, in float64 on the host:

1. the simulation's rigid state: mass M, centroid c, linear momentum P, angular momentum L about c, inertia
   I = tr(C) 1 - C with C = sum m r r^T (r = x - c);
2. the best-fit rotation R of the simulated mesh against the *current* stationary animation pose (Kabsch
   with the reflection fix d = sign det(U V^T); or yaw only about +y for ground-bound characters); never
   integrated from angular velocity, so it cannot drift;
3. the animation placed there: a = R q + c with q the pose recentred on its own mass centroid;
4. its velocities u = R u_local corrected so that sum m u = P and sum m r x u = L (the simulation's lever arms
   r), the angular correction solved with I (regularised when I is near singular).

Then sum m (a - x) = 0 and sum m r x (a - x) = 0 (Kabsch optimality), and sum m (u - v) = 0 and
sum m r x (u - v) = 0 (matching): uniform target springs exert no net force and no net torque, and global
motion is left to gravity, contact and drives, while the animation keeps the shape. With yaw only, the
rotation optimum holds only about +y, so the springs' torque about the horizontal axes is not zero (they keep
the character upright, as intended for ground-bound characters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Relative regularisation of the inertia tensor: (I + eps tr(I) 1)^-1 (near-collinear vertex sets).
INERTIA_REGULARISATION = 1e-12


@dataclass(frozen=True)
class RigidState:
    """mass [kg]; centroid [m] (3,); momentum [kg m/s] (3,); angular_momentum about the centroid [kg m^2/s]
    (3,); inertia about the centroid [kg m^2] (3, 3). All float64."""

    mass: float
    centroid: np.ndarray
    momentum: np.ndarray
    angular_momentum: np.ndarray
    inertia: np.ndarray

    @property
    def velocity(self) -> np.ndarray:
        """Centroid velocity [m/s] (3,)."""
        return self.momentum / self.mass

    @property
    def angular_velocity(self) -> np.ndarray:
        """Best-fit rigid angular velocity I^-1 L [rad/s] (3,) (bookkeeping only; never integrate it)."""
        return solve_inertia(self.inertia, self.angular_momentum)


def solve_inertia(inertia: np.ndarray, torque_like: np.ndarray) -> np.ndarray:
    """(I + eps tr(I) 1)^-1 b: exact for well-conditioned I, bounded for collinear vertex sets."""
    regularised = inertia + INERTIA_REGULARISATION * np.trace(inertia) * np.eye(3)
    return np.linalg.solve(regularised, torque_like)


def rigid_state(masses, x, v) -> RigidState:
    """Rigid state of a vertex set: masses [kg] (n,), positions [m] (n, 3), velocities [m/s] (n, 3)."""
    m = np.asarray(masses, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    mass = float(m.sum())
    if not mass > 0.0:
        raise ValueError("rigid_state: the vertex set has no mass")
    centroid = m @ x / mass
    r = x - centroid
    weighted = m[:, None] * r
    second = weighted.T @ r
    inertia = np.trace(second) * np.eye(3) - second
    return RigidState(mass, centroid, m @ v, _axial(weighted.T @ v), inertia)


def _axial(M: np.ndarray) -> np.ndarray:
    """The axial vector (3,) of the antisymmetric part of M = sum_i w_i r_i v_i^T (3, 3): sum_i w_i r_i x v_i.
    One matrix product instead of a cross product per row (np.cross on a character's few hundred rows costs
    about 86 us of call overhead, measured: 1.8 s of a 100-character frame's 21,370 calls)."""
    return np.array([M[1, 2] - M[2, 1], M[2, 0] - M[0, 2], M[0, 1] - M[1, 0]])


def _spin(omega: np.ndarray, r: np.ndarray) -> np.ndarray:
    """omega x r_i for every row of r (n, 3), as r W^T with W the cross-product matrix of omega (3,)."""
    wx, wy, wz = omega
    return r @ np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]).T


def best_rotation(masses, x, q, *, yaw_only: bool = False) -> np.ndarray:
    """The rotation R (3, 3) minimising sum m |R (q - q_c) - (x - x_c)|^2, a proper rotation (det +1).

    masses (n,); x: simulated positions [m] (n, 3); q: reference pose [m] (n, 3) (its centroid is removed).
    yaw_only: rotation about +y only, theta = atan2(A_02 - A_20, A_00 + A_22) with A = sum m r q^T.
    """
    m = np.asarray(masses, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    r = x - m @ x / m.sum()
    p = q - m @ q / m.sum()
    A = (m[:, None] * r).T @ p
    if yaw_only:
        theta = np.arctan2(A[0, 2] - A[2, 0], A[0, 0] + A[2, 2])
        c, s = np.cos(theta), np.sin(theta)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


@dataclass(frozen=True)
class Placement:
    """The animation placed on the simulation: targets [m] (n, 3), target velocities [m/s] (n, 3), the
    rotation R (3, 3) and centroid [m] (3,) used, and the simulation's rigid state."""

    positions: np.ndarray
    velocities: np.ndarray
    rotation: np.ndarray
    centroid: np.ndarray
    rigid: RigidState


def place_animation(masses, x, v, pose, pose_velocity, *, yaw_only: bool = False, match_momentum: bool = True,
                    active=None) -> Placement:
    """Place a stationary animation pose on the simulated character (the WALL-E rule, crowd-fcl.md 3.4).

    masses [kg] (n,); x [m], v [m/s] (n, 3): the simulated state; pose [m], pose_velocity [m/s] (n, 3): the
    animation in its own (stationary) frame. active: optional mask (n,) of the vertices that take part in
    the rigid state and the matching (pinned or kinematic vertices excluded); all others are placed too.
    match_momentum: correct the velocities so their linear and angular momentum equal the simulation's.
    """
    m = np.asarray(masses, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    weights = m if active is None else np.where(np.asarray(active, dtype=bool), m, 0.0)
    rigid = rigid_state(weights, x, v)
    rotation = best_rotation(weights, x, pose, yaw_only=yaw_only)
    local = pose - weights @ pose / rigid.mass
    positions = local @ rotation.T + rigid.centroid
    velocities = np.asarray(pose_velocity, dtype=np.float64) @ rotation.T
    if match_momentum:
        velocities = velocities + (rigid.momentum - weights @ velocities) / rigid.mass
        r = x - rigid.centroid
        missing = rigid.angular_momentum - _axial((weights[:, None] * r).T @ velocities)
        velocities = velocities + _spin(solve_inertia(rigid.inertia, missing), r)
    return Placement(positions, velocities, rotation, rigid.centroid, rigid)
