"""Sampling per-frame vertex positions by time: linear and uniform Catmull-Rom interpolation, and their exact
time derivatives.

Conventions. Frame ``k`` is authored at time ``k / fps`` [s]. A loop of ``frame_count`` frames has period
``frame_count / fps``: the last frame blends back into frame 0 and times wrap (negative times too). A non-loop
covers ``[0, (frame_count - 1) / fps]`` and clamps outside it, where its velocity is zero. Catmull-Rom is the
uniform spline through the frames (tangent ``(p[k+1] - p[k-1]) / 2`` per frame); the tangents of a non-loop's
end frames use a reflected neighbour (``p[-1] = 2 p[0] - p[1]``), so a linearly moving cycle stays linear to
the ends.

Every sample is a weighted sum of a few frames ("taps"): ``sum_j weights[t, j] * frames[indices[t, j]]``.
Velocities use the derivative weights, so they are the exact derivative of the interpolant, in m/s.
"""

from __future__ import annotations

import numpy as np

INTERPOLATIONS = ("linear", "catmull_rom")

# A time computed as k / fps lands within a few ulps of frame k; snapping it makes samples at authored frame
# times return the frame exactly instead of a 1e-16 blend with its neighbour.
_SNAP_ULPS = 8.0


def _frame_coordinates(times: np.ndarray, *, frame_count: int, fps: float,
                       loop: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment start frames (T,) int64 (not wrapped), segment parameters s in [0, 1] (T,) and a mask (T,) of
    the times where the interpolant moves (False where a non-loop is clamped)."""
    u = times * fps
    nearest = np.round(u)
    snap = np.abs(u - nearest) <= _SNAP_ULPS * np.finfo(np.float64).eps * np.maximum(np.abs(u), 1.0)
    u = np.where(snap, nearest, u)
    if loop:
        u = np.mod(u, frame_count)
        start = np.floor(u)
        return start.astype(np.int64), u - start, np.ones(u.shape, dtype=bool)
    moving = (u >= 0.0) & (u <= frame_count - 1)
    u = np.clip(u, 0.0, frame_count - 1)
    start = np.minimum(np.floor(u), frame_count - 2)
    return start.astype(np.int64), u - start, moving


def _catmull_rom_basis(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights (T, 4) of p[i-1], p[i], p[i+1], p[i+2] at parameter s, and their derivatives d/ds (T, 4)."""
    s2 = s * s
    s3 = s2 * s
    weights = 0.5 * np.stack([-s + 2.0 * s2 - s3,
                              2.0 - 5.0 * s2 + 3.0 * s3,
                              s + 4.0 * s2 - 3.0 * s3,
                              -s2 + s3], axis=1)
    derivative = 0.5 * np.stack([-1.0 + 4.0 * s - 3.0 * s2,
                                 -10.0 * s + 9.0 * s2,
                                 1.0 + 8.0 * s - 9.0 * s2,
                                 -2.0 * s + 3.0 * s2], axis=1)
    return weights, derivative


def _fold_reflected_ends(indices: np.ndarray, weights: np.ndarray, frame_count: int) -> None:
    """Replace the taps outside a non-loop (p[-1], p[frame_count]) by their reflections, in place."""
    before = indices[:, 0] < 0
    weights[before, 1] += 2.0 * weights[before, 0]
    weights[before, 2] -= weights[before, 0]
    weights[before, 0] = 0.0
    after = indices[:, 3] > frame_count - 1
    weights[after, 2] += 2.0 * weights[after, 3]
    weights[after, 1] -= weights[after, 3]
    weights[after, 3] = 0.0


def frame_taps(times, *, frame_count: int, fps: float, loop: bool,
               interpolation: str = "linear") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolation taps at the given times.

    times: [s], shape (time_count,). Returns (indices, weights, derivative_weights): frame indices, shape
    (time_count, tap_count) int64, all in range; weights (dimensionless) and derivative weights [1/s], both
    shape (time_count, tap_count) float64; tap_count is 2 (linear) or 4 (Catmull-Rom).
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1:
        raise ValueError(f"times must have shape (time_count,), got {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times must be finite")
    start, s, moving = _frame_coordinates(times, frame_count=frame_count, fps=fps, loop=loop)
    if interpolation == "linear":
        indices = np.stack([start, start + 1], axis=1)
        weights = np.stack([1.0 - s, s], axis=1)
        derivative = np.broadcast_to(np.array([-1.0, 1.0]), weights.shape).copy()
    else:
        indices = start[:, None] + np.arange(-1, 3)[None, :]
        weights, derivative = _catmull_rom_basis(s)
        if not loop:
            _fold_reflected_ends(indices, weights, frame_count)
            _fold_reflected_ends(indices, derivative, frame_count)
    indices = np.mod(indices, frame_count) if loop else np.clip(indices, 0, frame_count - 1)
    derivative *= fps
    derivative[~moving] = 0.0
    return indices, weights, derivative


def _weighted_sum(frames: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    # A loop over the (at most 4) taps instead of one gather avoids a (time_count, 4, vertex_count, 3) temporary.
    result = np.zeros((indices.shape[0],) + frames.shape[1:], dtype=np.float64)
    for i_tap in range(indices.shape[1]):
        result += weights[:, i_tap, None, None] * frames[indices[:, i_tap]]
    return result


def sample_frames(frames, times, *, fps: float, loop: bool, interpolation: str = "linear") -> np.ndarray:
    """Positions at the given times [m], shape (time_count, vertex_count, 3), float64.

    frames: per-frame positions [m], shape (frame_count, vertex_count, 3), frame_count >= 2. times: [s], shape
    (time_count,). fps: frames per second [1/s]. At authored frame times the result is the frame exactly.
    """
    frames = np.asarray(frames)
    indices, weights, _ = frame_taps(times, frame_count=len(frames), fps=fps, loop=loop,
                                     interpolation=interpolation)
    return _weighted_sum(frames, indices, weights)


def sample_frame_velocities(frames, times, *, fps: float, loop: bool,
                            interpolation: str = "linear") -> np.ndarray:
    """Velocities at the given times [m/s], shape (time_count, vertex_count, 3), float64: the time derivative
    of :func:`sample_frames`.

    Linear interpolation is piecewise linear, so its velocity is piecewise constant; at an authored frame time
    it is the velocity of the segment that starts there (the segment that ends there for a non-loop's last
    frame). Catmull-Rom velocities are continuous, across a loop's seam too.
    """
    frames = np.asarray(frames)
    indices, _, derivative = frame_taps(times, frame_count=len(frames), fps=fps, loop=loop,
                                        interpolation=interpolation)
    return _weighted_sum(frames, indices, derivative)


def sample_frames_and_velocities(frames, times, *, fps: float, loop: bool,
                                 interpolation: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """(:func:`sample_frames`, :func:`sample_frame_velocities`) at the same times from one computation of the
    taps: the same values, bit for bit, for about half the per-call cost where one time is sampled per call
    (a crowd character's pose every substep)."""
    frames = np.asarray(frames)
    indices, weights, derivative = frame_taps(times, frame_count=len(frames), fps=fps, loop=loop,
                                              interpolation=interpolation)
    return _weighted_sum(frames, indices, weights), _weighted_sum(frames, indices, derivative)
