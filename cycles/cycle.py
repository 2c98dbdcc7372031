"""The animation cycle: a rest surface plus per-frame vertex positions, sampled by time.

Conventions (the whole project's): +y is up, the ground plane is (x, z), lengths are metres, times seconds.
Frame ``k`` is authored at ``k / fps``. A loop of ``frame_count`` frames has period ``frame_count / fps`` (the
last frame blends back into frame 0); a non-loop covers ``(frame_count - 1) / fps`` and clamps outside it.

The optional locomotion channel is the root motion that :func:`cycles.stationary.make_stationary` removed:
per frame, a root translation [m] (the ground-plane position of the body's weighted centroid in the authored
world) and a yaw [rad] about +y. The authored (world) frame is recovered from the stationary one by
``world[k] = R_y(root_yaw[k] - root_yaw[0]) (frames[k] - root_translation[0]) + root_translation[k]``, with
``R_y(a)`` the right-handed rotation by ``a`` about +y (it turns +z toward +x); see
:func:`cycles.stationary.apply_locomotion`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import KW_ONLY, dataclass

import numpy as np

from .sampling import sample_frame_velocities, sample_frames


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array, copy=True)
    array.setflags(write=False)
    return array


def _finite_float_array(value, field: str, dtype, shape_text: str, ndim: int) -> np.ndarray:
    try:
        # Values beyond float32's range become inf here and are reported as not finite below.
        with np.errstate(over="ignore"):
            array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field} must be a numeric array of shape {shape_text}: {exc}") from None
    if array.ndim != ndim or (ndim > 1 and array.shape[-1] != 3):
        raise ValueError(f"{field} must have shape {shape_text}, got {array.shape}")
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        raise ValueError(f"{field} must be finite, found {array[tuple(bad[0])]} at index {tuple(bad[0].tolist())}")
    return array


def _faces_array(faces, vertex_count: int) -> np.ndarray:
    array = np.asarray(faces)
    if array.ndim != 2 or array.shape[1] != 3 or len(array) == 0:
        raise ValueError(f"faces must have shape (face_count, 3) with face_count >= 1, got {array.shape}")
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"faces must hold integer vertex indices, got dtype {array.dtype}")
    array = array.astype(np.int64)
    bad = np.flatnonzero(((array < 0) | (array >= vertex_count)).any(axis=1))
    if bad.size:
        row = array[bad[0]]
        value = int(row[(row < 0) | (row >= vertex_count)][0])
        raise ValueError(f"faces[{int(bad[0])}] has vertex index {value}, expected 0 <= index < {vertex_count} "
                         f"(the rest surface's vertex count)")
    return array


@dataclass(frozen=True, eq=False)
class Cycle:
    """A validated, read-only animation cycle.

    rest_vertices: rest surface positions [m], shape (vertex_count, 3), float64.
    faces: rest surface triangles, vertex indices, shape (face_count, 3), int64, outward (counter-clockwise).
    frames: per-frame positions [m], shape (frame_count, vertex_count, 3), float32, frame_count >= 2.
    fps: frames per second [1/s], finite and > 0.
    loop: True when the last frame blends back into the first.
    root_translation: locomotion channel, root positions [m], shape (frame_count, 3), float64, or None.
    root_yaw: locomotion channel, yaw about +y [rad], shape (frame_count,), float64, or None (both or neither).
    name: a label for messages and files.

    Arrays are copied and made read-only; use :meth:`replace` to derive a modified cycle (it validates again).
    """

    rest_vertices: np.ndarray
    faces: np.ndarray
    frames: np.ndarray
    _: KW_ONLY
    fps: float
    loop: bool = True
    root_translation: np.ndarray | None = None
    root_yaw: np.ndarray | None = None
    name: str = "cycle"

    def __post_init__(self):
        rest = _finite_float_array(self.rest_vertices, "rest_vertices", np.float64, "(vertex_count, 3)", 2)
        faces = _faces_array(self.faces, len(rest))
        frames = _finite_float_array(self.frames, "frames", np.float32, "(frame_count, vertex_count, 3)", 3)
        if frames.shape[1] != len(rest):
            raise ValueError(f"frames has {frames.shape[1]} vertices, expected {len(rest)} "
                             f"(the rest surface's vertex count)")
        if len(frames) < 2:
            raise ValueError(f"frames has {len(frames)} frame(s), expected at least 2")
        try:
            fps = float(self.fps)
        except (TypeError, ValueError):
            raise ValueError(f"fps must be a number, got {self.fps!r}") from None
        if not (np.isfinite(fps) and fps > 0.0):
            raise ValueError(f"fps must be finite and > 0, got {fps!r}")
        if not isinstance(self.loop, (bool, np.bool_)):
            raise ValueError(f"loop must be True or False, got {self.loop!r}")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if (self.root_translation is None) != (self.root_yaw is None):
            raise ValueError("root_translation and root_yaw must be given together (the locomotion channel), "
                             "got only " + ("root_yaw" if self.root_translation is None else "root_translation"))
        set_field = object.__setattr__
        if self.root_translation is not None:
            translation = _finite_float_array(self.root_translation, "root_translation", np.float64,
                                              "(frame_count, 3)", 2)
            yaw = _finite_float_array(self.root_yaw, "root_yaw", np.float64, "(frame_count,)", 1)
            for field, array in (("root_translation", translation), ("root_yaw", yaw)):
                if len(array) != len(frames):
                    raise ValueError(f"{field} has {len(array)} frames, expected {len(frames)} "
                                     f"(the frame count of frames)")
            set_field(self, "root_translation", _read_only(translation))
            set_field(self, "root_yaw", _read_only(yaw))
        set_field(self, "rest_vertices", _read_only(rest))
        set_field(self, "faces", _read_only(faces))
        set_field(self, "frames", _read_only(frames))
        set_field(self, "fps", fps)
        set_field(self, "loop", bool(self.loop))

    @property
    def vertex_count(self) -> int:
        return len(self.rest_vertices)

    @property
    def face_count(self) -> int:
        return len(self.faces)

    @property
    def frame_count(self) -> int:
        return len(self.frames)

    @property
    def duration(self) -> float:
        """Time the cycle covers [s]: the period frame_count / fps for a loop, (frame_count - 1) / fps
        otherwise."""
        return (self.frame_count if self.loop else self.frame_count - 1) / self.fps

    @property
    def has_locomotion(self) -> bool:
        return self.root_translation is not None

    def replace(self, **changes) -> Cycle:
        """A new cycle with the given fields changed, validated again."""
        return dataclasses.replace(self, **changes)

    def sample_many(self, times, *, interpolation: str = "linear") -> np.ndarray:
        """Positions [m], shape (time_count, vertex_count, 3), float64, at times [s], shape (time_count,)."""
        return sample_frames(self.frames, times, fps=self.fps, loop=self.loop, interpolation=interpolation)

    def velocity_many(self, times, *, interpolation: str = "linear") -> np.ndarray:
        """Velocities [m/s], shape (time_count, vertex_count, 3), float64: the time derivative of the
        interpolant at times [s], shape (time_count,)."""
        return sample_frame_velocities(self.frames, times, fps=self.fps, loop=self.loop,
                                       interpolation=interpolation)

    def sample(self, time: float, *, interpolation: str = "linear") -> np.ndarray:
        """Positions [m], shape (vertex_count, 3), float64, at time [s] ("linear" or "catmull_rom")."""
        return self.sample_many(_scalar_time(time), interpolation=interpolation)[0]

    def velocity(self, time: float, *, interpolation: str = "linear") -> np.ndarray:
        """Velocities [m/s], shape (vertex_count, 3), float64, at time [s] ("linear" or "catmull_rom")."""
        return self.velocity_many(_scalar_time(time), interpolation=interpolation)[0]

    def __repr__(self) -> str:
        return (f"Cycle(name={self.name!r}, vertex_count={self.vertex_count}, face_count={self.face_count}, "
                f"frame_count={self.frame_count}, fps={self.fps:g}, loop={self.loop}, "
                f"has_locomotion={self.has_locomotion})")


def _scalar_time(time) -> np.ndarray:
    if np.ndim(time) != 0:
        raise ValueError(f"time must be a scalar [s], got shape {np.shape(time)}; use sample_many for arrays")
    return np.array([time], dtype=np.float64)
