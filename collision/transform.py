"""Keyed rigid transforms: translation keys interpolated linearly, rotation keys by slerp (Shoemake 1985).

A pose maps local collider coordinates to world ones: ``world = R(t) @ local + c(t)``. Between two keys the
motion is a screw of constant linear velocity (c_{i+1} - c_i) / dt_i and constant world angular velocity
R_i a theta / dt_i, where (a, theta) is the axis-angle of R_i^T R_{i+1} taken the short way round; so the
velocity of a world point r carried by the collider is v + omega x (r - c(t)) exactly, not a finite
difference. Outside the keyed range the first or last key is held (zero velocity). Quaternions are (w, x, y,
z), unit, pure numpy float64.
"""

from __future__ import annotations

import numpy as np


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrices, shape (..., 3, 3), from unit quaternions (w, x, y, z), shape (..., 4)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_to_quaternion(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z), shape (4,), of a rotation matrix (3, 3) (Shepperd's stable branch)."""
    R = np.asarray(R, np.float64)
    trace = np.trace(R)
    diag = np.diag(R)
    k = int(np.argmax([trace, *diag]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[m, m])
        q = np.zeros(4)
        q[0] = (R[m, j] - R[j, m]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + m] = (R[m, i] + R[i, m]) / s
    q = np.asarray(q, np.float64)
    return q / np.linalg.norm(q)


def axis_angle_quaternion(axis, angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` [rad] about ``axis`` (3,)."""
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(0.5 * angle)], np.sin(0.5 * angle) * axis])


def _multiply(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _relative_axis_angle(qa, qb):
    """(axis, angle) of qa^-1 qb in qa's frame, angle in [0, pi]; axis x for no rotation."""
    rel = _multiply(qa * np.array([1.0, -1.0, -1.0, -1.0]), qb)
    if rel[0] < 0.0:
        rel = -rel
    s = np.linalg.norm(rel[1:])
    angle = 2.0 * np.arctan2(s, rel[0])
    axis = rel[1:] / s if s > 0.0 else np.array([1.0, 0.0, 0.0])
    return axis, angle


class KeyedTransform:
    """A rigid transform keyed in time.

    times: key times [s], shape (K,), strictly increasing (K >= 1). translations: frame origins [m], shape
    (K, 3) (default zeros). rotations: unit quaternions (w, x, y, z), shape (K, 4), or rotation matrices,
    shape (K, 3, 3) (default identity).
    """

    def __init__(self, times, translations=None, rotations=None):
        times = np.asarray(times, np.float64).reshape(-1)
        if times.size < 1 or not np.isfinite(times).all() or (np.diff(times) <= 0).any():
            raise ValueError(f"KeyedTransform.times: expected finite, strictly increasing times, got {times}")
        k = times.size
        translations = np.zeros((k, 3)) if translations is None else np.asarray(translations, np.float64)
        if translations.shape != (k, 3) or not np.isfinite(translations).all():
            raise ValueError(f"KeyedTransform.translations: expected finite shape ({k}, 3), "
                             f"got {translations.shape}")
        if rotations is None:
            quats = np.tile([1.0, 0.0, 0.0, 0.0], (k, 1))
        else:
            rotations = np.asarray(rotations, np.float64)
            if rotations.shape == (k, 3, 3):
                quats = np.array([matrix_to_quaternion(r) for r in rotations])
            elif rotations.shape == (k, 4):
                norms = np.linalg.norm(rotations, axis=1)
                if not (np.isfinite(norms).all() and (norms > 0).all()):
                    raise ValueError("KeyedTransform.rotations: quaternions must be finite and non-zero")
                quats = rotations / norms[:, None]
            else:
                raise ValueError(f"KeyedTransform.rotations: expected shape ({k}, 4) quaternions or "
                                 f"({k}, 3, 3) matrices, got {rotations.shape}")
        self.times = times
        self.translations = translations
        self.quaternions = quats
        # The keys' matrices, for the poses held before the first key and after the last (a static collider's
        # every substep: 21 us a pose from its quaternion, measured) and the segments' angular velocities.
        self._key_rotations = quaternion_to_matrix(quats)
        self._segments = [_relative_axis_angle(quats[i], quats[i + 1]) for i in range(k - 1)]

    @classmethod
    def static(cls, translation=(0.0, 0.0, 0.0), rotation=None) -> "KeyedTransform":
        """A transform that never moves (one key)."""
        rotations = None if rotation is None else np.asarray(rotation, np.float64)[None]
        return cls([0.0], np.asarray(translation, np.float64)[None], rotations)

    def _segment(self, t: float):
        """(i, s): the key segment [t_i, t_{i+1}) holding t and the fraction s in [0, 1]; None outside."""
        if self.times.size < 2 or t < self.times[0] or t >= self.times[-1]:
            return None
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        return i, (t - self.times[i]) / (self.times[i + 1] - self.times[i])

    def quaternion(self, t: float) -> np.ndarray:
        """Unit quaternion (w, x, y, z) at time t [s]."""
        seg = self._segment(float(t))
        if seg is None:
            return self.quaternions[0 if t < self.times[0] else -1].copy()
        i, s = seg
        axis, angle = self._segments[i]
        return _multiply(self.quaternions[i], axis_angle_quaternion(axis, s * angle))

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, c) at time t [s]: rotation (3, 3) and origin [m] (3,)."""
        seg = self._segment(float(t))
        if seg is None:
            key = 0 if t < self.times[0] else -1
            return self._key_rotations[key].copy(), self.translations[key].copy()
        i, s = seg
        c = (1.0 - s) * self.translations[i] + s * self.translations[i + 1]
        return quaternion_to_matrix(self.quaternion(t)), c

    def velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(v, omega) at time t [s]: origin velocity [m/s] and world angular velocity [rad/s], each (3,).

        Right-continuous at keys (the velocity of the segment that starts there)."""
        seg = self._segment(float(t))
        if seg is None:
            return np.zeros(3), np.zeros(3)
        i, _ = seg
        dt = self.times[i + 1] - self.times[i]
        axis, angle = self._segments[i]
        omega = self._key_rotations[i] @ axis * (angle / dt)
        return (self.translations[i + 1] - self.translations[i]) / dt, omega

    def point_velocity(self, points, t: float) -> np.ndarray:
        """Velocity [m/s] of world points (N, 3) carried by the transform at time t: v + omega x (r - c)."""
        _, c = self.pose(t)
        v, omega = self.velocity(t)
        return v + np.cross(omega, np.asarray(points, np.float64) - c)
