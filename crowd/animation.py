"""Per-frame surface animations for the secondary-motion mode.

Accepted files:

- ``.npz`` with ``frames`` (frame_count, vertex_count, 3) and ``fps`` (a scalar), the bare layout of
  ``docs/secondary.md``; a full cycle archive (:mod:`cycles` npz layout) works too;
- an OBJ/PLY sequence ``name.####.obj`` (``fps`` required: the files store none);
- any other format :func:`cycles.read_cycle` reads (our HDF5 cycles, USD point caches).

The vertex order must be the character's surface order (for a tet mesh character: its boundary vertices in
ascending tet-vertex order; a full per-tet-vertex animation is also accepted and reduced to the surface).
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger("crowd.animation")


@dataclass(frozen=True, eq=False)
class Animation:
    """frames: surface points [m], shape (frame_count, surface_count, 3), float64, finite; fps [1/s] > 0."""

    frames: np.ndarray
    fps: float
    source: str = "animation"

    @property
    def frame_count(self) -> int:
        return len(self.frames)


def check_animation(frames, fps, *, surface_count: int, source: str, tet_vertices=None,
                    tet_vertex_count: int | None = None) -> Animation:
    """Validate frames against a surface of ``surface_count`` points; errors name ``source`` and the field.

    tet_vertices, tet_vertex_count: the surface's tet-vertex indices and the mesh's vertex count (conforming
    characters), so an animation of every tet vertex is reduced to the surface.
    """
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise ValueError(f"{source}: frames: expected shape (frame_count, vertex_count, 3), got {frames.shape}")
    if not np.issubdtype(frames.dtype, np.number):
        raise ValueError(f"{source}: frames: expected numbers, got dtype {frames.dtype}")
    if tet_vertices is not None and frames.shape[1] == tet_vertex_count != surface_count:
        frames = frames[:, tet_vertices]
    if frames.shape[1] != surface_count:
        raise ValueError(f"{source}: frames: {frames.shape[1]} vertices per frame, expected {surface_count} "
                         f"(the character's surface vertex count)")
    if len(frames) < 2:
        raise ValueError(f"{source}: frames: {len(frames)} frame(s), expected at least 2")
    frames = frames.astype(np.float64)
    bad = np.argwhere(~np.isfinite(frames))
    if bad.size:
        i_frame, i_vert = (int(v) for v in bad[0][:2])
        raise ValueError(f"{source}: frames[{i_frame}] vertex {i_vert} is not finite (NaN or Inf); expected "
                         f"finite positions in every frame")
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: fps: expected a number, got {fps!r}") from None
    if not (np.isfinite(fps) and fps > 0.0):
        raise ValueError(f"{source}: fps: expected a finite frame rate > 0, got {fps!r}")
    return Animation(frames=frames, fps=fps, source=source)


def load_animation(path, *, surface_count: int, fps: float | None = None, tet_vertices=None,
                   tet_vertex_count: int | None = None) -> Animation:
    """Read an animation file (see the module docstring); ``fps`` overrides the file's frame rate.

    Raises FileNotFoundError for a missing file, ValueError naming the file and field for anything invalid.
    """
    path = Path(path)
    source = str(path)
    if path.suffix.lower() == ".npz" and "#" not in path.name:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: animation file not found")
        from cycles.io import open_npz

        with open_npz(path) as archive:
            if "frames" not in archive.files:
                raise ValueError(f"{path}: missing key 'frames' (expected 'frames' of shape "
                                 f"(frame_count, vertex_count, 3) and 'fps')")
            if fps is None and "fps" not in archive.files:
                raise ValueError(f"{path}: missing key 'fps' (or pass --fps)")
            try:
                frames = archive["frames"]
                stored_fps = archive["fps"] if "fps" in archive.files else None
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
                raise ValueError(f"{path}: cannot read an array ({exc})") from None
        if fps is None:
            if stored_fps.shape != ():
                raise ValueError(f"{path}: fps: expected a single value, got shape {stored_fps.shape}")
            fps = stored_fps.item()
        elif stored_fps is not None and stored_fps.shape == ():
            _warn_fps_override(path, stored_fps.item(), fps)
        return check_animation(frames, fps, surface_count=surface_count, source=source,
                               tet_vertices=tet_vertices, tet_vertex_count=tet_vertex_count)
    from cycles import read_cycle

    if fps is None or "#" in path.name:  # a sequence stores no frame rate
        cycle = read_cycle(path, fps=fps, loop=False)
    else:
        cycle = read_cycle(path, loop=False)
        _warn_fps_override(path, cycle.fps, fps)
        cycle = cycle.replace(fps=fps)
    return check_animation(cycle.frames, cycle.fps, surface_count=surface_count, source=source,
                           tet_vertices=tet_vertices, tet_vertex_count=tet_vertex_count)


def _warn_fps_override(path, stored, fps) -> None:
    """A warning where ``--fps`` replaces a different frame rate the file stores (a retimed animation plays
    faster or slower than authored, and its dynamics change with it)."""
    try:
        stored = float(stored)
    except (TypeError, ValueError):
        return  # check_animation names a bad stored value only where it is used
    if abs(stored - float(fps)) > 1e-9 * max(abs(stored), 1.0):
        log.warning("%s: --fps %g replaces the frame rate the file stores (%g fps): the animation plays %.3gx as "
                    "fast as authored", path, float(fps), stored, float(fps) / stored)
