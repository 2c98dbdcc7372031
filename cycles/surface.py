"""Triangle-surface geometry used by cycles: per-vertex area weights, signed volume, closedness, and the
repair of inside-out surfaces.

Conventions. Vertices are positions [m], shape (vertex_count, 3), float64. Faces are vertex indices, shape
(face_count, 3), int64, counter-clockwise seen from outside, so (v1 - v0) x (v2 - v0) is an outward normal and
a closed surface has a positive signed volume.
"""

from __future__ import annotations

import numpy as np

# An open surface is flipped only when its cone volume is negative and at least this fraction of the volume a
# sphere of the same area encloses (A^1.5 / (6 sqrt(pi))): for an open surface the sign depends on the missing
# patch, and a nearly flat sheet encloses almost nothing either way. A sphere scores 1, a 1.7 m box figure 0.5.
OPEN_FLIP_ENCLOSURE = 0.1


def face_areas(vertices, faces) -> np.ndarray:
    """Triangle areas [m^2], shape (face_count,)."""
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)


def vertex_areas(vertices, faces) -> np.ndarray:
    """Per-vertex areas [m^2], shape (vertex_count,): a third of the area of every incident triangle
    (barycentric lumping), so they sum to the surface area. Vertices in no face get zero."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    areas = np.zeros(len(vertices), dtype=np.float64)
    np.add.at(areas, faces.ravel(), np.repeat(face_areas(vertices, faces) / 3.0, 3))
    return areas


def face_cone_volumes(vertices, faces, *, apex=None) -> np.ndarray:
    """Signed volumes [m^3], shape (face_count,), of the tets (apex, v0, v1, v2): positive when the face's
    normal points away from apex. apex: [m], shape (3,); defaults to the area-weighted centroid of the
    surface, which makes the sum independent of where the surface sits."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if apex is None:
        weights = vertex_areas(vertices, faces)
        total = weights.sum()
        apex = weights @ vertices / total if total > 0.0 else vertices.mean(axis=0)
    corners = vertices[faces] - np.asarray(apex, dtype=np.float64)
    return np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6.0


def signed_volume(vertices, faces) -> float:
    """Signed enclosed volume [m^3]: positive for a closed, outward-oriented surface. For an open surface it is
    the volume of the cones from the area-weighted centroid, a measure of orientation only."""
    return float(face_cone_volumes(vertices, faces).sum())


def is_closed(faces) -> bool:
    """True when every directed edge appears once and its reverse once: a watertight, consistently oriented
    surface (a manifold without boundary). faces: shape (face_count, 3)."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = np.unique(edges, axis=0)
    if len(directed) != len(edges):
        return False
    reversed_edges = np.unique(edges[:, ::-1], axis=0)
    return bool(np.array_equal(directed, reversed_edges))


def is_inside_out(vertices, faces) -> bool:
    """True when the surface is oriented inward: a closed surface with negative signed volume, or an open one
    whose signed volume is clearly negative (below -OPEN_FLIP_ENCLOSURE times a same-area sphere's volume)."""
    volume = signed_volume(vertices, faces)
    if is_closed(faces):
        return volume < 0.0
    sphere_volume = face_areas(vertices, faces).sum() ** 1.5 / (6.0 * np.sqrt(np.pi))
    return volume < -OPEN_FLIP_ENCLOSURE * sphere_volume


def flipped_faces(faces) -> np.ndarray:
    """The faces with reversed orientation, shape (face_count, 3): corners (v0, v2, v1)."""
    return np.ascontiguousarray(np.asarray(faces)[:, [0, 2, 1]])
