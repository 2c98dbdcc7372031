"""Stationary cycles: root motion out (kept as a locomotion channel), and loop closure.

Follows ``shared/research/crowd-fcl.md`` section 3.3, in this project's y-up convention. Per frame k, with
per-vertex weights w (rest-surface vertex areas by default):

1. weighted centroid ``c_k = sum_i w_i a_ik / sum_i w_i``;
2. yaw ``theta_k`` about +y by weighted 2D shape matching (Kabsch) of the ground-plane offsets
   ``r_i = (a_ik - c_k)_(x,z)`` against frame 0's ``q_i = (a_i0 - c_0)_(x,z)``: ``theta_k`` maximises
   ``sum_i w_i r_i . R(theta) q_i``, so ``theta_k = atan2(sum w (r_x q_z - r_z q_x), sum w (r_x q_x + r_z q_z))``.
   Only rotations are searched, so there is no reflection case to guard; matching every frame against frame 0
   (not the previous frame) keeps errors from accumulating, and the angles are unwrapped over the frames so the
   yaw is continuous (consecutive frames must turn by less than pi);
3. ground-plane root ``h_k = (c_kx, 0, c_kz)``; stationary frame ``R_y(-theta_k) (a_k - h_k) + h_0``: the
   ground-plane translation and the yaw are removed, vertical motion, pitch and roll stay in the pose, and
   frame 0 keeps its place, so an already stationary cycle is unchanged.

The weights are the barycentric vertex areas of the rest surface (area, not mass: a cycle has no tets). The
simulation's centroid uses tet masses; pass those (mapped to the surface) as ``vertex_weights`` where the two
must agree.

Loop closure works on the seam residual ``e = frames[0] - (3 frames[N-1] - 3 frames[N-2] + frames[N-3])``: the
difference between frame N of a seamless loop (frame 0 again) and the quadratic continuation of the last three
frames. Quadratic, not linear, so a smooth cycle that already loops has a residual of third order in the frame
step (a linear continuation would report its curvature as a seam error).
"""

from __future__ import annotations

import numpy as np

from .cycle import Cycle
from .surface import vertex_areas

CLOSE_LOOP_METHODS = ("distribute", "crossfade")

# Yaw is undefined when the ground-plane offsets have (almost) no extent: a vertical line of points.
_YAW_DEGENERATE = 1e-12


def yaw_rotations(yaw) -> np.ndarray:
    """Rotations R_y(yaw) about +y, shape (frame_count, 3, 3); yaw [rad], shape (frame_count,). Right-handed:
    a positive yaw turns +z toward +x."""
    yaw = np.asarray(yaw, dtype=np.float64)
    cos, sin = np.cos(yaw), np.sin(yaw)
    rotations = np.zeros(yaw.shape + (3, 3), dtype=np.float64)
    rotations[..., 0, 0] = cos
    rotations[..., 0, 2] = sin
    rotations[..., 1, 1] = 1.0
    rotations[..., 2, 0] = -sin
    rotations[..., 2, 2] = cos
    return rotations


def _weights_array(vertex_weights, vertex_count: int) -> np.ndarray:
    weights = np.asarray(vertex_weights, dtype=np.float64)
    if weights.shape != (vertex_count,):
        raise ValueError(f"vertex_weights must have shape ({vertex_count},) (one per vertex), got {weights.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0.0) or not weights.sum() > 0.0:
        raise ValueError("vertex_weights must be finite and >= 0 with a positive sum")
    return weights


def weighted_centroids(frames, vertex_weights) -> np.ndarray:
    """Weighted centroids [m], shape (frame_count, 3); frames [m] (frame_count, vertex_count, 3), weights
    (vertex_count,) >= 0."""
    weights = np.asarray(vertex_weights, dtype=np.float64)
    return np.einsum("v,kvc->kc", weights, np.asarray(frames, dtype=np.float64)) / weights.sum()


def extract_yaw(frames, vertex_weights, *, centroids=None) -> np.ndarray:
    """Yaw of every frame relative to frame 0 about +y [rad], shape (frame_count,), unwrapped, yaw[0] = 0.

    frames: [m], shape (frame_count, vertex_count, 3). vertex_weights: shape (vertex_count,). centroids:
    weighted centroids [m], shape (frame_count, 3), computed when None.
    """
    frames = np.asarray(frames, dtype=np.float64)
    weights = np.asarray(vertex_weights, dtype=np.float64)
    if centroids is None:
        centroids = weighted_centroids(frames, weights)
    offsets = frames[:, :, [0, 2]] - np.asarray(centroids)[:, None, [0, 2]]
    reference = offsets[0]
    dot = np.einsum("v,kvc,vc->k", weights, offsets, reference)
    cross = np.einsum("v,kv->k", weights, offsets[:, :, 0] * reference[None, :, 1]
                      - offsets[:, :, 1] * reference[None, :, 0])
    scale = np.einsum("v,kv,v->k", weights, np.linalg.norm(offsets, axis=2), np.linalg.norm(reference, axis=1))
    bad = np.flatnonzero(np.hypot(dot, cross) <= _YAW_DEGENERATE * scale)
    if bad.size or not scale[0] > 0.0:
        i_frame = int(bad[0]) if bad.size else 0
        raise ValueError(f"frames[{i_frame}]: yaw is undefined, the weighted surface has no extent in the "
                         f"ground plane (x, z)")
    return np.unwrap(np.arctan2(cross, dot))


def apply_locomotion(frames, root_translation, root_yaw) -> np.ndarray:
    """World frames [m], shape (frame_count, vertex_count, 3), float64, from stationary frames and a locomotion
    channel: ``R_y(root_yaw[k] - root_yaw[0]) (frames[k] - root_translation[0]) + root_translation[k]``.

    frames: stationary positions [m], shape (frame_count, vertex_count, 3). root_translation: [m], shape
    (frame_count, 3). root_yaw: [rad], shape (frame_count,).
    """
    frames = np.asarray(frames, dtype=np.float64)
    root_translation = np.asarray(root_translation, dtype=np.float64)
    root_yaw = np.asarray(root_yaw, dtype=np.float64)
    rotations = yaw_rotations(root_yaw - root_yaw[0])
    local = frames - root_translation[0]
    return np.einsum("kij,kvj->kvi", rotations, local) + root_translation[:, None, :]


def make_stationary(cycle: Cycle, *, vertex_weights=None) -> Cycle:
    """The cycle with its ground-plane root motion removed and kept as its locomotion channel.

    vertex_weights: shape (vertex_count,), >= 0; defaults to the rest surface's vertex areas. The returned
    cycle's frames are the stationary poses (float32), root_translation the ground-plane centroid path [m]
    (y = 0 as extracted) and root_yaw the unwrapped yaw [rad] with root_yaw[0] = 0, so that
    :func:`apply_locomotion` gives back the input frames. A cycle that already has a locomotion channel gets
    the residual root motion of its frames composed into that channel (which keeps its root_yaw[0]), so
    applying the result's channel gives what applying the input's channel gave.
    """
    weights = (vertex_areas(cycle.rest_vertices, cycle.faces) if vertex_weights is None
               else _weights_array(vertex_weights, cycle.vertex_count))
    frames = cycle.frames.astype(np.float64)
    centroids = weighted_centroids(frames, weights)
    yaw = extract_yaw(frames, weights, centroids=centroids)
    ground = centroids * np.array([1.0, 0.0, 1.0])
    unrotate = yaw_rotations(-yaw)
    stationary = np.einsum("kij,kvj->kvi", unrotate, frames - ground[:, None, :]) + ground[0]
    if cycle.has_locomotion:
        # world = T_old(k) T_new(k) stationary; T_new pivots about ground[0] and T_old about its own
        # root_translation[0], so the composed channel pivots about ground[0] with summed yaw.
        old_rotations = yaw_rotations(cycle.root_yaw - cycle.root_yaw[0])
        translation = (np.einsum("kij,kj->ki", old_rotations, ground - cycle.root_translation[0])
                       + cycle.root_translation)
        yaw = yaw + cycle.root_yaw
    else:
        translation = ground
    return cycle.replace(frames=stationary.astype(np.float32), root_translation=translation, root_yaw=yaw)


def seam_residual(frames) -> np.ndarray:
    """Seam residual of a loop [m], shape (vertex_count, 3), float64: frame 0 minus the quadratic continuation
    ``3 frames[N-1] - 3 frames[N-2] + frames[N-3]`` of the last three frames to frame N. frames: [m], shape
    (frame_count, vertex_count, 3), frame_count >= 3."""
    frames = np.asarray(frames, dtype=np.float64)
    if len(frames) < 3:
        raise ValueError(f"frames has {len(frames)} frame(s), the seam residual needs at least 3")
    return frames[0] - (3.0 * frames[-1] - 3.0 * frames[-2] + frames[-3])


def close_loop(cycle: Cycle, *, method: str = "distribute", crossfade_frames: int | None = None) -> Cycle:
    """The cycle made seamless as a loop (its seam residual, see :func:`seam_residual`, becomes zero to round-off).

    method "distribute": frame k moves by ``(k / N) e`` for all N frames, a linear ramp over the whole cycle
    (the drift of a cycle that does not come back is spread evenly, as in crowd-fcl.md 3.3 step 4).
    method "crossfade": only the last ``crossfade_frames`` frames move, frame ``N - m + j`` by
    ``(j + 1) / (m + 1) e`` for m = crossfade_frames: the tail is blended from the authored motion toward the
    same motion shifted to land on frame 0. A blend of positions toward frame 0 itself would stall the motion
    before the seam. "distribute" is the crossfade over N - 1 frames. Both ramps are linear, so the quadratic
    continuation that defines the residual follows them exactly; crossfade needs crossfade_frames >= 3 (the
    last three frames must lie on the ramp) and <= N - 1.

    The locomotion channel is left as it is (it does not loop: the root advances every cycle). The result has
    loop=True.
    """
    if method not in CLOSE_LOOP_METHODS:
        raise ValueError(f"method must be one of {', '.join(CLOSE_LOOP_METHODS)}, got {method!r}")
    frame_count = cycle.frame_count
    if frame_count < 4:
        raise ValueError(f"frames has {frame_count} frames, close_loop needs at least 4")
    if method == "distribute":
        if crossfade_frames is not None:
            raise ValueError("crossfade_frames is only used with method='crossfade'")
        ramp_count = frame_count - 1
    else:
        if crossfade_frames is None or not 3 <= int(crossfade_frames) <= frame_count - 1:
            raise ValueError(f"crossfade_frames must be an integer with 3 <= crossfade_frames <= {frame_count - 1} "
                             f"(frame_count - 1), got {crossfade_frames!r}")
        ramp_count = int(crossfade_frames)
    residual = seam_residual(cycle.frames)
    weights = np.zeros(frame_count, dtype=np.float64)
    weights[frame_count - ramp_count:] = np.arange(1, ramp_count + 1) / (ramp_count + 1)
    frames = cycle.frames.astype(np.float64) + weights[:, None, None] * residual[None]
    return cycle.replace(frames=frames.astype(np.float32), loop=True)
