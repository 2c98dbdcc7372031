"""Small synthetic surfaces and cycles for the cycles tests (y-up, metres)."""

from __future__ import annotations

import numpy as np
import trimesh

from cycles import Cycle


def icosphere(*, subdivisions: int = 2, radius: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented sphere: vertices [m] (vertex_count, 3) float64, faces (face_count, 3)."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def deformed_box() -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward box 0.4 x 1.7 x 0.25 m, subdivided and bent so it has no symmetry; feet near y = 0."""
    mesh = trimesh.creation.box(extents=(0.4, 1.7, 0.25)).subdivide().subdivide()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    x, y, z = vertices.T
    bent = np.stack([x + 0.08 * y ** 2 + 0.05 * z, y + 0.85 + 0.03 * x, z + 0.1 * x * y + 0.04 * y], axis=1)
    return bent, np.asarray(mesh.faces, dtype=np.int64)


def breathing_frames(vertices: np.ndarray, faces: np.ndarray, *, frame_count: int) -> np.ndarray:
    """A stationary cycle of the surface [m], (frame_count, vertex_count, 3) float32, built so that its
    area-weighted ground-plane centroid stays put and its best-fit yaw is zero by construction: per frame a
    uniform (x, z) scale about the ground-plane centroid (its shape-matching matrix is then symmetric), a
    vertical bob and a vertical ripple (neither moves x or z)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    vertex_area = np.zeros(len(vertices))
    np.add.at(vertex_area, faces.ravel(), np.repeat(mesh.area_faces / 3.0, 3))
    centroid = vertex_area @ vertices / vertex_area.sum()
    phase = 2.0 * np.pi * np.arange(frame_count) / frame_count
    frames = np.repeat(vertices[None], frame_count, axis=0)
    ground = np.array([centroid[0], 0.0, centroid[2]])
    frames[:, :, [0, 2]] = (ground[[0, 2]] + (1.0 + 0.1 * np.sin(phase))[:, None, None]
                            * (vertices[None, :, [0, 2]] - ground[[0, 2]]))
    frames[:, :, 1] += (0.03 * np.sin(2.0 * phase)[:, None]
                        + 0.02 * np.sin(3.0 * vertices[None, :, 0] + phase[:, None]))
    return frames.astype(np.float32)


def rotation_y(angle: float) -> np.ndarray:
    """The right-handed rotation by angle [rad] about +y, written out independently of cycles."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def moving_cycle(*, frame_count: int = 6, fps: float = 16.0, loop: bool = False) -> tuple[Cycle, np.ndarray]:
    """A sphere translating at constant velocity, (cycle, velocity [m/s] shape (3,)). With the default fps
    every position is a dyadic fraction, exact in float32, so frame differences are exact too."""
    vertices, faces = icosphere(subdivisions=1)
    vertices = np.round(vertices * 64.0) / 64.0
    velocity = np.array([0.75, -0.25, 1.5])
    step = velocity / fps
    frames = vertices[None] + np.arange(frame_count)[:, None, None] * step
    return Cycle(vertices, faces, frames.astype(np.float32), fps=fps, loop=loop, name="moving"), velocity
