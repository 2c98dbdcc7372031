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
    return _solve_inertias(np.asarray(inertia)[None], np.asarray(torque_like)[None])[0]


def rigid_state(masses, x, v) -> RigidState:
    """Rigid state of a vertex set: masses [kg] (n,), positions [m] (n, 3), velocities [m/s] (n, 3)."""
    m = np.asarray(masses, dtype=np.float64)
    return rigid_states(m, x, v, np.array([0, len(m)])).one(0)


@dataclass(frozen=True)
class RigidStates:
    """:class:`RigidState` of k vertex sets at once, each field with a leading (k,) axis, the lever arms
    ``r`` = x - centroid [m] (n, 3) of every row and ``weighted_r`` = m r [kg m] (n, 3)."""

    mass: np.ndarray
    centroid: np.ndarray
    momentum: np.ndarray
    angular_momentum: np.ndarray
    inertia: np.ndarray
    r: np.ndarray
    weighted_r: np.ndarray

    def one(self, j: int) -> RigidState:
        """Set j's :class:`RigidState`."""
        return RigidState(float(self.mass[j]), self.centroid[j], self.momentum[j], self.angular_momentum[j],
                          self.inertia[j])


def _segments(starts, n: int) -> np.ndarray:
    starts = np.asarray(starts, dtype=np.int64)
    if starts.ndim != 1 or len(starts) < 2 or starts[0] != 0 or starts[-1] != n or (starts[1:] <= starts[:-1]).any():
        raise ValueError(f"rigid layer: starts must rise from 0 to the row count {n} with no empty set, "
                         f"got {starts.tolist()[:8]}")
    return starts


def _rows(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per-set values (k, ...) onto their rows: repeated (n, ...), or the one set's value (...) to broadcast."""
    return values[0] if len(values) == 1 else np.repeat(values, np.diff(starts), axis=0)


def _set_products(left: np.ndarray, right: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """left_j^T right_j for every set j (rows starts[j]:starts[j + 1]): left (n,) or (n, a), right (n, b) ->
    (k, b) or (k, a, b). One small matrix product per set: a crowd's rigid layer is a few of these per
    character, where elementwise passes over the whole crowd with (n, 3, 3) temporaries cost as much as a
    few dozen numpy calls per character did (both about 28 ms for 100 characters, measured)."""
    k = len(starts) - 1
    out = np.empty((k,) + left.shape[1:] + right.shape[1:])
    for j in range(k):
        a, b = starts[j], starts[j + 1]
        out[j] = left[a:b].T @ right[a:b]
    return out


def rigid_states(masses, x, v, starts) -> RigidStates:
    """Rigid states of k vertex sets stored one after another: masses [kg] (n,), positions [m] (n, 3),
    velocities [m/s] (n, 3); set j is rows starts[j]:starts[j + 1] (starts (k + 1,), from 0 to n)."""
    return _rigid_states(np.asarray(masses, dtype=np.float64), np.asarray(x, dtype=np.float64),
                         np.asarray(v, dtype=np.float64), _segments(starts, len(masses)))[0]


def _rigid_states(m, x, v, starts, pose=None):
    """(RigidStates, p, A) for :func:`rigid_states`; with a reference ``pose`` (n, 3) also p, the poses recentred
    on their own mass centroids (n, 3), and the Kabsch matrices A = sum m r p^T (k, 3, 3) (else None, None)."""
    mass = np.add.reduceat(m, starts[:-1])
    if not (mass > 0.0).all():
        raise ValueError(f"rigid_state: vertex set {int(np.argmin(mass > 0.0))} has no mass")
    columns = [x, v] if pose is None else [x, v, pose]
    firsts = _set_products(m, np.concatenate(columns, axis=1), starts)  # sum m x, sum m v (, sum m q)
    centroid, momentum = firsts[:, 0:3] / mass[:, None], firsts[:, 3:6]
    r = x - _rows(centroid, starts)
    columns = [r, v]
    p = None
    if pose is not None:
        p = pose - _rows(firsts[:, 6:9] / mass[:, None], starts)
        columns.append(p)
    weighted = m[:, None] * r
    seconds = _set_products(weighted, np.concatenate(columns, axis=1), starts)
    second = seconds[:, :, 0:3]
    inertia = np.trace(second, axis1=1, axis2=2)[:, None, None] * np.eye(3) - second
    states = RigidStates(mass, centroid, momentum, _axial(seconds[:, :, 3:6]), inertia, r, weighted)
    return states, p, (None if pose is None else seconds[:, :, 6:9])


def _axial(M: np.ndarray) -> np.ndarray:
    """The axial vectors (k, 3) of the antisymmetric parts of M_j = sum_i w_i r_i v_i^T (k, 3, 3):
    sum_i w_i r_i x v_i, from the 3x3 products instead of a cross product per row
    (np.cross on a character's few hundred rows costs about 86 us of call overhead, measured: 1.8 s of a
    100-character frame's 21,370 calls)."""
    return np.stack([M[:, 1, 2] - M[:, 2, 1], M[:, 2, 0] - M[:, 0, 2], M[:, 0, 1] - M[:, 1, 0]], axis=1)


def _solve_inertias(inertia: np.ndarray, torque_like: np.ndarray) -> np.ndarray:
    """:func:`solve_inertia` for (k, 3, 3) and (k, 3)."""
    trace = np.trace(inertia, axis1=1, axis2=2)
    regularised = inertia + INERTIA_REGULARISATION * trace[:, None, None] * np.eye(3)
    return np.linalg.solve(regularised, torque_like[:, :, None])[:, :, 0]


def best_rotation(masses, x, q, *, yaw_only: bool = False) -> np.ndarray:
    """The rotation R (3, 3) minimising sum m |R (q - q_c) - (x - x_c)|^2, a proper rotation (det +1).

    masses (n,); x: simulated positions [m] (n, 3); q: reference pose [m] (n, 3) (its centroid is removed).
    yaw_only: rotation about +y only, theta = atan2(A_02 - A_20, A_00 + A_22) with A = sum m r q^T.
    """
    m = np.asarray(masses, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    starts = np.array([0, len(m)])
    _, _, A = _rigid_states(m, x, np.zeros_like(x), starts, np.asarray(q, dtype=np.float64))
    return _rotations(A, np.array([yaw_only]))[0]


def _rotations(A: np.ndarray, yaw_only: np.ndarray) -> np.ndarray:
    """:func:`best_rotation` (k, 3, 3) from the Kabsch matrices A (k, 3, 3), yaw only where ``yaw_only`` (k,)."""
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0.0] = 1.0
    U[:, :, 2] *= d[:, None]
    R = U @ Vt  # U diag(1, 1, d) V^T
    if yaw_only.any():
        theta = np.arctan2(A[:, 0, 2] - A[:, 2, 0], A[:, 0, 0] + A[:, 2, 2])
        c, s = np.cos(theta), np.sin(theta)
        zero, one = np.zeros_like(c), np.ones_like(c)
        yaw = np.stack([np.stack([c, zero, s], 1), np.stack([zero, one, zero], 1), np.stack([-s, zero, c], 1)], 1)
        R = np.where(yaw_only[:, None, None], yaw, R)
    return R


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
    positions, velocities, rotations, states = place_animations(
        m, x, v, pose, pose_velocity, np.array([0, len(m)]), yaw_only=np.array([yaw_only]),
        match_momentum=match_momentum, active=active)
    rigid = states.one(0)
    return Placement(positions, velocities, rotations[0], rigid.centroid, rigid)


def place_animations(masses, x, v, pose, pose_velocity, starts, *, yaw_only, match_momentum: bool = True,
                     active=None):
    """:func:`place_animation` for k characters stored one after another (rows starts[j]:starts[j + 1] are
    character j, starts (k + 1,)), with a few small matrix products per character and the rest as whole-crowd
    array operations. yaw_only (k,) bool. Returns (positions [m] (n, 3), velocities [m/s] (n, 3), rotations
    (k, 3, 3), the simulation's :class:`RigidStates`). Each character's result depends only on its own rows."""
    m = np.asarray(masses, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    starts = _segments(starts, len(m))
    weights = m if active is None else np.where(np.asarray(active, dtype=bool), m, 0.0)
    states, local, A = _rigid_states(weights, x, np.asarray(v, dtype=np.float64), starts,
                                     np.asarray(pose, dtype=np.float64))
    rotations = _rotations(A, np.asarray(yaw_only, dtype=bool))
    u = np.asarray(pose_velocity, dtype=np.float64)
    positions, velocities = np.empty_like(x), np.empty_like(x)
    for j, R in enumerate(rotations):
        a, b = starts[j], starts[j + 1]
        positions[a:b] = local[a:b] @ R.T + states.centroid[j]
        velocities[a:b] = u[a:b] @ R.T
    if match_momentum:
        drift = (states.momentum - _set_products(weights, velocities, starts)) / states.mass[:, None]
        velocities += _rows(drift, starts)
        missing = states.angular_momentum - _axial(_set_products(states.weighted_r, velocities, starts))
        velocities += np.cross(_rows(_solve_inertias(states.inertia, missing), starts), states.r)
    return positions, velocities, rotations, states
