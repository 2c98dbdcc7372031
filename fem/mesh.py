"""Tetrahedral meshes: pure numpy geometry functions and the validated, read-only :class:`TetMesh`.

Conventions. Vertices are positions [m], shape (vertex_count, 3), float64. Tets are vertex indices, shape
(tet_count, 4). A tet (x0, x1, x2, x3) is positively oriented when det(Dm) > 0, where the edge matrix Dm has
columns x1 - x0, x2 - x0, x3 - x0. Corner ``c`` of tet ``i_tet`` has the flat corner id ``i_tet * 4 + c``.
"""

from __future__ import annotations

import functools

import numpy as np

# Face i is opposite corner i, ordered so (v1 - v0) x (v2 - v0) points out of a positively oriented tet.
_LOCAL_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)

#: Tets with |det Dm| <= DEGENERATE_TOLERANCE * L^3 (L = bounding-box diagonal) are rejected by TetMesh.
DEGENERATE_TOLERANCE = 1e-12


def _vertices_array(vertices, where: str) -> np.ndarray:
    array = np.asarray(vertices, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{where}vertices must have shape (vertex_count, 3), got {array.shape}")
    return array


def _tets_array(tets, vertex_count: int | None, where: str) -> np.ndarray:
    array = np.asarray(tets)
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f"{where}tets must have shape (tet_count, 4), got {array.shape}")
    if array.size and not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{where}tets must hold integer vertex indices, got dtype {array.dtype}")
    array = array.astype(np.int64, copy=False)
    if vertex_count is not None and array.size:
        bad = np.flatnonzero(((array < 0) | (array >= vertex_count)).any(axis=1))
        if bad.size:
            i_tet = int(bad[0])
            row = array[i_tet]
            value = int(row[(row < 0) | (row >= vertex_count)][0])
            raise ValueError(f"{where}tets[{i_tet}] has vertex index {value}, "
                             f"expected 0 <= index < {vertex_count}")
    return array


def _corners(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Corner positions [m], shape (tet_count, 4, 3)."""
    return vertices[tets]


def _edge_matrices_from_corners(corners: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray((corners[:, 1:, :] - corners[:, :1, :]).transpose(0, 2, 1))


def determinants(edge_matrices: np.ndarray) -> np.ndarray:
    """det of each 3x3 matrix, shape (n, 3, 3) -> (n,), as the explicit triple product of its columns: no LU
    pivoting, so the value depends only on the entries (and it is 3x cheaper than ``np.linalg.det``)."""
    e1, e2, e3 = edge_matrices[:, :, 0], edge_matrices[:, :, 1], edge_matrices[:, :, 2]
    # e2 x e3 written out: the products and differences of np.cross, without its per-call axis shuffles and
    # temporaries (a crowd checks 200k rest stretches per substep: 6.3 -> 2.6 ms).
    cross = np.empty_like(e1)
    np.subtract(e2[:, 1] * e3[:, 2], e2[:, 2] * e3[:, 1], out=cross[:, 0])
    np.subtract(e2[:, 2] * e3[:, 0], e2[:, 0] * e3[:, 2], out=cross[:, 1])
    np.subtract(e2[:, 0] * e3[:, 1], e2[:, 1] * e3[:, 0], out=cross[:, 2])
    return np.einsum("ij,ij->i", e1, cross)


def _face_cross_products(corners: np.ndarray) -> np.ndarray:
    """(v1 - v0) x (v2 - v0) of the 4 local faces [m^2], shape (tet_count, 4, 3); face i is opposite corner i.
    """
    face_corners = corners[:, _LOCAL_FACES, :]
    origin = face_corners[:, :, 0]
    return np.cross(face_corners[:, :, 1] - origin, face_corners[:, :, 2] - origin)


def _face_areas(corners: np.ndarray) -> np.ndarray:
    """Areas of the 4 local faces [m^2], shape (tet_count, 4)."""
    return 0.5 * np.linalg.norm(_face_cross_products(corners), axis=2)


def tet_edge_matrices(vertices, tets) -> np.ndarray:
    """Edge matrices [m], shape (tet_count, 3, 3), columns x1 - x0, x2 - x0, x3 - x0.

    vertices: positions [m], shape (vertex_count, 3). tets: vertex indices, shape (tet_count, 4).
    """
    vertices = _vertices_array(vertices, "")
    tets = _tets_array(tets, len(vertices), "")
    return _edge_matrices_from_corners(_corners(vertices, tets))


def tet_signed_volumes(vertices, tets) -> np.ndarray:
    """Signed volumes det(Dm) / 6 [m^3], shape (tet_count,); negative for inverted tets."""
    return determinants(tet_edge_matrices(vertices, tets)) / 6.0


def boundary_faces(tets) -> np.ndarray:
    """Faces used by exactly one tet, shape (face_count, 3), int32.

    Each face keeps the winding of the tet that owns it, so for positively oriented tets the normal
    (v1 - v0) x (v2 - v0) points out of the mesh. Faces are sorted lexicographically by their sorted vertex
    triple. Raises ValueError for a face shared by 3 or more tets (non-manifold).
    """
    tets = _tets_array(tets, None, "")
    faces = tets[:, _LOCAL_FACES].reshape(-1, 3)
    if not len(faces):
        return np.zeros((0, 3), dtype=np.int32)
    keys, first, counts = np.unique(np.sort(faces, axis=1), axis=0, return_index=True, return_counts=True)
    crowded = np.flatnonzero(counts > 2)
    if crowded.size:
        face = keys[crowded[0]].tolist()
        raise ValueError(f"tets: face {face} is shared by {int(counts[crowded[0]])} tets, expected at most 2 "
                         f"(non-manifold; {crowded.size} such faces)")
    return faces[first[counts == 1]].astype(np.int32)


def tet_min_altitudes(vertices, tets) -> np.ndarray:
    """Smallest vertex-to-opposite-face distance of each tet [m], shape (tet_count,); 0 for degenerate tets.

    The altitude over face i is 3 |V| / area_i, so the smallest one sits over the largest face.
    """
    vertices = _vertices_array(vertices, "")
    tets = _tets_array(tets, len(vertices), "")
    corners = _corners(vertices, tets)
    volumes = np.abs(determinants(_edge_matrices_from_corners(corners))) / 6.0
    largest_area = _face_areas(corners).max(axis=1, initial=0.0)
    return np.divide(3.0 * volumes, largest_area, out=np.zeros_like(volumes), where=largest_area > 0.0)


def tet_quality(vertices, tets) -> np.ndarray:
    """Radius ratio 3 r_in / r_circ, shape (tet_count,): 1 for the regular tet, 0 for a flat one.

    The sign is the orientation's: inverted tets get the negative ratio so inversions stay visible.
    """
    vertices = _vertices_array(vertices, "")
    tets = _tets_array(tets, len(vertices), "")
    corners = _corners(vertices, tets)
    edges = _edge_matrices_from_corners(corners)
    det = determinants(edges)
    a, b, c = edges[:, :, 0], edges[:, :, 1], edges[:, :, 2]
    # Circumcentre offset from x0 is w / (2 det) with this w, so r_circ = |w| / (2 |det|); with
    # r_in = 3 |V| / area_sum and V = det / 6 the ratio 3 r_in / r_circ becomes 3 det^2 / (area_sum |w|).
    w = (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, c)
         + np.einsum("ij,ij->i", b, b)[:, None] * np.cross(c, a)
         + np.einsum("ij,ij->i", c, c)[:, None] * np.cross(a, b))
    denominator = _face_areas(corners).sum(axis=1) * np.linalg.norm(w, axis=1)
    ratio = np.divide(3.0 * det * det, denominator, out=np.zeros_like(det), where=denominator > 0.0)
    return np.sign(det) * ratio


def _density_array(density, tet_count: int, where: str) -> np.ndarray:
    array = np.asarray(density, dtype=np.float64)
    if array.ndim == 0:
        array = np.full(tet_count, float(array))
    elif array.shape != (tet_count,):
        raise ValueError(f"{where}density must be a scalar or have shape ({tet_count},), got {array.shape}")
    bad = np.flatnonzero(~(np.isfinite(array) & (array > 0.0)))
    if bad.size:
        raise ValueError(f"{where}density[{int(bad[0])}] is {float(array[bad[0]])!r}, "
                         f"expected a finite value > 0 kg/m^3")
    return array


def _lumped_masses(tets: np.ndarray, volumes: np.ndarray, vertex_count: int, density) -> np.ndarray:
    densities = _density_array(density, len(tets), "")
    corner_masses = np.repeat(densities * np.abs(volumes) / 4.0, 4)
    return np.bincount(tets.ravel(), weights=corner_masses, minlength=vertex_count)


def lumped_vertex_masses(vertices, tets, density) -> np.ndarray:
    """Lumped vertex masses [kg], shape (vertex_count,): each tet gives density * |V| / 4 to each corner.

    density: [kg/m^3], a scalar or shape (tet_count,).
    """
    vertices = _vertices_array(vertices, "")
    tets = _tets_array(tets, len(vertices), "")
    volumes = determinants(_edge_matrices_from_corners(_corners(vertices, tets))) / 6.0
    return _lumped_masses(tets, volumes, len(vertices), density)


def vertex_tet_incidence(tets, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-to-corner adjacency in CSR form: (offsets, entries).

    offsets: shape (vertex_count + 1,), int32. entries: shape (4 * tet_count,), int32, flat corner ids
    ``i_tet * 4 + corner``; vertex i owns entries[offsets[i]:offsets[i + 1]], ascending. Gathering per-corner
    forces in this fixed order makes the sums bitwise reproducible.
    """
    tets = _tets_array(tets, vertex_count, "")
    corner_vertices = tets.ravel()
    # A stable sort keeps corners of one vertex in ascending corner id, i.e. by tet, then by local corner.
    entries = np.argsort(corner_vertices, kind="stable").astype(np.int32)
    offsets = np.zeros(vertex_count + 1, dtype=np.int32)
    np.cumsum(np.bincount(corner_vertices, minlength=vertex_count), out=offsets[1:])
    return offsets, entries


def deformation_gradients(vertices_rest, tets, positions) -> np.ndarray:
    """Deformation gradients F = Ds Dm^-1 (dimensionless), shape (tet_count, 3, 3).

    vertices_rest: rest positions [m], shape (vertex_count, 3). positions: deformed positions [m], same shape.
    """
    vertices_rest = _vertices_array(vertices_rest, "")
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != vertices_rest.shape:
        raise ValueError(f"positions must have shape {vertices_rest.shape}, got {positions.shape}")
    rest = tet_edge_matrices(vertices_rest, tets)
    return tet_edge_matrices(positions, tets) @ np.linalg.inv(rest)


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


class TetMesh:
    """A validated tet mesh with positively oriented tets; its arrays are read-only.

    vertices: rest positions [m], shape (vertex_count, 3), float64. tets: vertex indices, shape (tet_count, 4),
    int32. Negatively oriented input tets are flipped by swapping their last two indices; ``reoriented_count``
    says how many were. Raises ValueError naming the mesh and the field for malformed input, zero-volume tets
    and vertices used by no tet.
    """

    def __init__(self, vertices, tets, *, name: str = "mesh"):
        self.name = str(name)
        where = f"TetMesh {self.name!r}: "
        vertices = np.array(_vertices_array(vertices, where), dtype=np.float64, copy=True)
        tets = _tets_array(tets, None, where)
        if not len(vertices) or not len(tets):
            raise ValueError(f"{where}mesh is empty ({len(vertices)} vertices, {len(tets)} tets), "
                             f"expected at least 4 vertices and 1 tet")
        bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
        if bad.size:
            raise ValueError(f"{where}vertices[{int(bad[0])}] = {vertices[bad[0]].tolist()} is not finite "
                             f"({bad.size} non-finite vertices)")
        tets = _tets_array(tets, len(vertices), where)
        sorted_rows = np.sort(tets, axis=1)
        bad = np.flatnonzero((sorted_rows[:, 1:] == sorted_rows[:, :-1]).any(axis=1))
        if bad.size:
            raise ValueError(f"{where}tets[{int(bad[0])}] = {tets[bad[0]].tolist()} repeats a vertex, "
                             f"expected 4 distinct indices")
        det = determinants(_edge_matrices_from_corners(_corners(vertices, tets)))
        diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
        threshold = DEGENERATE_TOLERANCE * diagonal ** 3
        bad = np.flatnonzero(np.abs(det) <= threshold)
        if bad.size:
            raise ValueError(f"{where}tets[{int(bad[0])}] has zero volume (|det Dm| = {abs(det[bad[0]]):.3g} "
                             f"<= {threshold:.3g}, i.e. {DEGENERATE_TOLERANCE:g} * bounding-box diagonal^3); "
                             f"{bad.size} degenerate tets")
        unused = np.flatnonzero(np.bincount(tets.ravel(), minlength=len(vertices)) == 0)
        if unused.size:
            raise ValueError(f"{where}{unused.size} vertices are used by no tet "
                             f"(first: vertices[{int(unused[0])}]); they would get zero mass")
        inverted = det < 0.0
        tets = tets.astype(np.int32)
        tets[inverted] = tets[inverted][:, [0, 1, 3, 2]]
        self.reoriented_count = int(inverted.sum())
        self.vertices = _frozen(vertices)
        self.tets = _frozen(tets)

    @property
    def vertex_count(self) -> int:
        return len(self.vertices)

    @property
    def tet_count(self) -> int:
        return len(self.tets)

    @functools.cached_property
    def rest_edge_matrices(self) -> np.ndarray:
        """Rest edge matrices Dm [m], shape (tet_count, 3, 3)."""
        return _frozen(tet_edge_matrices(self.vertices, self.tets))

    @functools.cached_property
    def rest_inverse(self) -> np.ndarray:
        """Dm^-1 [1/m], shape (tet_count, 3, 3)."""
        return _frozen(np.linalg.inv(self.rest_edge_matrices))

    @functools.cached_property
    def rest_volumes(self) -> np.ndarray:
        """Rest volumes [m^3], shape (tet_count,), all positive."""
        return _frozen(determinants(self.rest_edge_matrices) / 6.0)

    @functools.cached_property
    def total_volume(self) -> float:
        """Sum of rest volumes [m^3]."""
        return float(self.rest_volumes.sum())

    @functools.cached_property
    def boundary_faces(self) -> np.ndarray:
        """Outward-wound boundary triangles, shape (face_count, 3), int32; see :func:`boundary_faces`."""
        return _frozen(boundary_faces(self.tets))

    @functools.cached_property
    def boundary_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices on the boundary, shape (boundary_vertex_count,), int32."""
        return _frozen(np.unique(self.boundary_faces).astype(np.int32))

    @functools.cached_property
    def min_altitudes(self) -> np.ndarray:
        """Smallest altitude of each tet [m], shape (tet_count,)."""
        return _frozen(tet_min_altitudes(self.vertices, self.tets))

    @functools.cached_property
    def quality(self) -> np.ndarray:
        """Radius ratio 3 r_in / r_circ of each tet, shape (tet_count,), in (0, 1]."""
        return _frozen(tet_quality(self.vertices, self.tets))

    @functools.cached_property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) [m], each shape (3,)."""
        return _frozen(self.vertices.min(axis=0)), _frozen(self.vertices.max(axis=0))

    @functools.cached_property
    def vertex_tet_incidence(self) -> tuple[np.ndarray, np.ndarray]:
        """(offsets, entries) CSR vertex-to-corner map; see :func:`vertex_tet_incidence`."""
        offsets, entries = vertex_tet_incidence(self.tets, self.vertex_count)
        return _frozen(offsets), _frozen(entries)

    def vertex_masses(self, density) -> np.ndarray:
        """Lumped vertex masses [kg], shape (vertex_count,); density [kg/m^3] scalar or shape (tet_count,)."""
        try:
            return _lumped_masses(self.tets, self.rest_volumes, self.vertex_count, density)
        except ValueError as exc:
            raise ValueError(f"TetMesh {self.name!r}: {exc}") from None

    def deformation_gradients(self, positions) -> np.ndarray:
        """F = Ds Dm^-1, shape (tet_count, 3, 3), for deformed positions [m] of shape (vertex_count, 3)."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != self.vertices.shape:
            raise ValueError(f"TetMesh {self.name!r}: positions must have shape {self.vertices.shape}, "
                             f"got {positions.shape}")
        return _edge_matrices_from_corners(_corners(positions, self.tets)) @ self.rest_inverse

    def __repr__(self) -> str:
        low, high = self.bounds
        return (f"TetMesh({self.name!r}, vertex_count={self.vertex_count}, tet_count={self.tet_count}, "
                f"volume={self.total_volume:.6g} m^3, bounds={low.tolist()}..{high.tolist()})")
