"""What a preview draws of a shot cache: the characters' surfaces per frame, the colliders rebuilt from the
resolved scene (posed at each frame's time) and a ground grid.

Everything is assembled into one triangle mesh with a material per face (one per character, one for the
colliders, one for the ground), so the renderer draws a frame in one pass. Pure numpy + h5py, no taichi.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import palette
from .renderer import Material

log = logging.getLogger(__name__)

#: Ground grid: cells per side of the quad (small triangles stay clear of the near plane).
GROUND_CELLS = 16


def open_shot_cache(path):
    """The shot cache at ``path`` opened read-only (an h5py.File); it may still be being written (the reader
    takes no file lock: :func:`crowd.surface_cache.open_cache`). FileNotFoundError or ValueError naming the
    file."""
    from ..shot_cache import FORMAT
    from ..surface_cache import open_cache

    return open_cache(path, FORMAT, "shot cache")


class ShotFrames:
    """A shot cache opened for reading frame by frame. Frame numbers are the shot's (``frame_start`` is the
    cache's first frame); only the first ``frames_done`` frames are valid."""

    def __init__(self, path):
        self.path = Path(path)
        self._file = f = open_shot_cache(self.path)
        self.fps = float(f.attrs["fps"])
        self.frame_start = int(f.attrs["frame_start"])
        self.frames_done = int(f.attrs["frames_done"])
        self.complete = bool(f.attrs["complete"])
        self.scene = json.loads(f.attrs["scene"])
        self.names = json.loads(f.attrs["character_names"])
        groups = [f["characters"][n] for n in self.names]
        self._points = [g["points"] for g in groups]
        counts = [len(g["rest_points"]) for g in groups]
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.faces = [g["faces"][()] for g in groups]

    @property
    def frame_end(self) -> int:
        """The last valid frame (inclusive); frame_start - 1 when none is written yet."""
        return self.frame_start + self.frames_done - 1

    def points(self, frame: int) -> np.ndarray:
        """All characters' surface points [m] at ``frame``, concatenated in order, shape (V, 3) float32."""
        i = frame - self.frame_start
        if not 0 <= i < self.frames_done:
            raise ValueError(f"{self.path}: frame {frame} is not in the cache's written frames "
                             f"{self.frame_start}..{self.frame_end}")
        if not self._points:
            return np.zeros((0, 3), np.float32)
        return np.concatenate([p[i] for p in self._points]).astype(np.float32, copy=False)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) [m] (3,) over every written frame of every character; a unit box when empty."""
        lower, upper = np.full(3, np.inf), np.full(3, -np.inf)
        for p in self._points:
            for i in range(self.frames_done):
                frame = p[i]
                if len(frame):
                    lower, upper = np.minimum(lower, frame.min(axis=0)), np.maximum(upper, frame.max(axis=0))
        if not np.isfinite(lower).all():
            return np.array([-0.5, 0.0, -0.5]), np.array([0.5, 1.0, 0.5])
        return lower, upper

    def time(self, frame: int) -> float:
        """Shot time [s] of ``frame`` (colliders are keyed in it): 0 at the scene's first frame."""
        first = int(self.scene.get("shot", {}).get("frame_start", self.frame_start))
        return (frame - first) / self.fps

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def rebuild_colliders(scene: dict) -> list:
    """collision colliders of a resolved scene's JSON (``Shot.resolved_json``); mesh colliders whose file
    cannot be read are left out with a warning."""
    from ..resolve import build_colliders
    from ..scene import ColliderConfig

    def tuples(value):
        return tuple(tuples(v) for v in value) if isinstance(value, list) else value

    fields = {f.name for f in dataclasses.fields(ColliderConfig)}
    out = []
    for i, data in enumerate(scene.get("colliders", [])):
        try:
            config = ColliderConfig(**{k: tuples(v) for k, v in data.items() if k in fields})
            out += build_colliders(SimpleNamespace(colliders=(config,), path=scene.get("path", ".")))
        except (OSError, ValueError, TypeError, KeyError) as exc:
            log.warning("preview: collider %d (%s) is not drawn: %s", i, data.get("kind", "?"), exc)
    return out


def grid_spacing(extent: float) -> float:
    """A round grid spacing [m] giving at most about 40 lines across ``extent`` [m]."""
    for s in (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0):
        if extent / s <= 40.0:
            return s
    return 10.0 ** math.ceil(math.log10(extent / 40.0))


def _quad(centre, u, v, half: float, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """A square of side 2 * half [m] in the plane of unit vectors u, v about centre: (V, 3), (F, 3)."""
    s = np.linspace(-half, half, cells + 1)
    a, b = np.meshgrid(s, s, indexing="ij")
    vertices = centre + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    k = (i * (cells + 1) + j).reshape(-1)
    faces = np.concatenate([np.c_[k, k + cells + 1, k + 1], np.c_[k + 1, k + cells + 1, k + cells + 2]])
    return vertices, faces


def _plane_basis(normal) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors u, v spanning the plane of ``normal``, u as close to +x as the plane allows."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(u) < 1e-6:
        u = np.array([0.0, 0.0, 1.0]) - n[2] * n
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _collider_local_mesh(collider) -> tuple[np.ndarray, np.ndarray] | None:
    """Triangles of a bounded collider in its local frame, or None for planes."""
    import trimesh

    from collision import ColliderBox, ColliderCapsule, ColliderMesh, ColliderSphere

    if isinstance(collider, ColliderSphere):
        m = trimesh.creation.icosphere(subdivisions=3, radius=collider.radius)
    elif isinstance(collider, ColliderBox):
        m = trimesh.creation.box(extents=2.0 * collider.half_extents)
    elif isinstance(collider, ColliderCapsule):
        m = trimesh.creation.capsule(height=2.0 * collider.half_length, radius=collider.radius, count=[24, 12])
        return np.asarray(m.vertices)[:, [0, 2, 1]] * [1.0, 1.0, -1.0], np.asarray(m.faces)  # z axis -> y
    elif isinstance(collider, ColliderMesh):
        return collider.vertices, collider.faces
    else:
        return None
    return np.asarray(m.vertices), np.asarray(m.faces)


class ShotScene:
    """The preview mesh of a shot: ``faces`` (F, 3), ``face_material`` (F,), ``materials`` and
    ``points(frame)`` -> (V, 3) float32 [m]. Characters first (in cache order), then colliders and ground
    squares; ``character_materials[i]`` is character i's material index (its palette colour). Each plane has
    its own gridded material, its grid fixed to the plane."""

    def __init__(self, frames: ShotFrames, *, bounds=None):
        self.frames = frames
        lower, upper = frames.bounds() if bounds is None else bounds
        centre = 0.5 * (lower + upper)
        half_xz = max(0.5 * float(np.hypot(upper[0] - lower[0], upper[2] - lower[2])), 0.5)
        ground_half = 1.5 * half_xz + 0.5
        spacing = grid_spacing(2.0 * ground_half)
        self.materials = [Material(tuple(palette.character_colour(i))) for i in range(len(frames.names))]
        self.character_materials = list(range(len(frames.names)))
        collider_material = len(self.materials)
        self.materials.append(Material(palette.COLLIDER))
        t0 = frames.time(frames.frame_start)
        self._parts = []  # (collider, or None when fixed in the world; its local vertices): posed per frame
        self._grids = []  # (material index, plane collider, or None for the reference grid)
        faces = [f + o for f, o in zip(frames.faces, frames.offsets)]
        face_material = [np.full(len(f), i, np.int32) for i, f in enumerate(frames.faces)]
        count = int(frames.offsets[-1])

        def add(collider, vertices, triangles, material):
            nonlocal count
            self._parts.append((collider, np.asarray(vertices, float)))
            faces.append(np.asarray(triangles) + count)
            face_material.append(np.full(len(triangles), material, np.int32))
            count += len(vertices)

        def add_grid(collider, point, u, v):
            self._grids.append((len(self.materials), collider))
            self.materials.append(Material(palette.GROUND, spacing, tuple(point), tuple(u), tuple(v)))

        for c in rebuild_colliders(frames.scene):
            local = _collider_local_mesh(c)
            if local is not None:
                add(c, *local, collider_material)
                continue
            # A plane: a finite gridded square fixed to it, under the crowd's footprint at the first frame.
            R, origin = c.pose(t0)
            local_centre = R.T @ (centre - origin)
            local_centre -= np.dot(local_centre - c.point, c.normal) * c.normal
            u, v = _plane_basis(c.normal)
            add_grid(c, c.point, u, v)
            add(c, *_quad(local_centre, u, v, ground_half, GROUND_CELLS), len(self.materials) - 1)
        if not self._grids:  # no plane in the scene: a reference grid under the lowest point
            x, z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
            add_grid(None, (0.0, lower[1], 0.0), x, z)
            add(None, *_quad(np.array([centre[0], lower[1], centre[2]]), x, z, ground_half, GROUND_CELLS),
                len(self.materials) - 1)
        self.faces = np.concatenate(faces).astype(np.int32)
        self.face_material = np.concatenate(face_material)
        self.vertex_count = count

    def materials_at(self, frame: int) -> list:
        """Materials at ``frame``: the grid of a keyed plane moves with it."""
        materials = list(self.materials)
        t = self.frames.time(frame)
        for index, c in self._grids:
            if c is not None and c.transform is not None:
                g = materials[index]
                R, origin = c.pose(t)
                materials[index] = Material(g.albedo, g.grid_spacing, tuple(R @ np.asarray(g.grid_origin) + origin),
                                            tuple(R @ np.asarray(g.grid_u)), tuple(R @ np.asarray(g.grid_v)))
        return materials

    def points(self, frame: int) -> np.ndarray:
        """World vertices [m] of the whole preview mesh at ``frame``, shape (vertex_count, 3) float32."""
        t = self.frames.time(frame)
        parts = [self.frames.points(frame)]
        for c, local in self._parts:
            if c is None:
                parts.append(local)
            else:
                R, origin = c.pose(t)
                parts.append(local @ R.T + origin)
        return np.concatenate(parts).astype(np.float32)
