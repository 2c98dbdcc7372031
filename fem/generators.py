"""Structured tet meshes of an axis-aligned box: Kuhn (6 tets per cube) and body-centred cubic (BCC).

Grid corners are numbered lexicographically with x fastest: corner (i, j, k) has index
i + (nx + 1) * (j + (ny + 1) * k).
"""

from __future__ import annotations

import itertools
import numbers

import numpy as np

from .mesh import TetMesh


def _cells_tuple(cells, generator: str) -> tuple[int, int, int]:
    values = tuple(cells) if isinstance(cells, (tuple, list, np.ndarray)) else None
    if (values is None or len(values) != 3
            or not all(isinstance(n, numbers.Integral) and not isinstance(n, bool) and n > 0 for n in values)):
        raise ValueError(f"{generator}: cells must be 3 positive integers (nx, ny, nz), got {cells!r}")
    return int(values[0]), int(values[1]), int(values[2])


def _vector3(value, field: str, generator: str, *, positive: bool) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = None
    expected = "3 finite numbers > 0" if positive else "3 finite numbers"
    if (array is None or array.shape != (3,) or not np.isfinite(array).all()
            or (positive and (array <= 0).any())):
        raise ValueError(f"{generator}: {field} must be {expected}, got {value!r}")
    return array


def _grid_corners(cells: tuple[int, int, int], step: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Corner positions [m], shape ((nx + 1)(ny + 1)(nz + 1), 3), x fastest."""
    nx, ny, nz = cells
    k, j, i = np.meshgrid(np.arange(nz + 1), np.arange(ny + 1), np.arange(nx + 1), indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
    return origin + ijk * step


def _corner_index(cells: tuple[int, int, int], i, j, k):
    nx, ny, _ = cells
    return i + (nx + 1) * (j + (ny + 1) * k)


def _cube_origins(cells: tuple[int, int, int]) -> np.ndarray:
    """(i, j, k) of every cube, shape (cube_count, 3), x fastest."""
    nx, ny, nz = cells
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)


def _oriented(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    # Orientation is settled numerically: the combinatorial sign depends on axis and edge, and a sign slip
    # here would only show up as a nonzero TetMesh.reoriented_count.
    edges = vertices[tets[:, 1:]] - vertices[tets[:, :1]]
    det = np.einsum("ij,ij->i", edges[:, 0], np.cross(edges[:, 1], edges[:, 2]))
    tets = tets.copy()
    tets[det < 0] = tets[det < 0][:, [0, 1, 3, 2]]
    return tets


def box_tet_mesh(cells, size, *, origin=(0.0, 0.0, 0.0), name: str = "box") -> TetMesh:
    """Box [origin, origin + size] [m] split into nx * ny * nz cubes of 6 Kuhn tets each.

    Every Kuhn tet runs along the cube's main diagonal from local corner (0, 0, 0) to (1, 1, 1), stepping one
    axis at a time; as every cube uses the same diagonal direction the mesh is conforming.
    cells: (nx, ny, nz) positive integers. size: (lx, ly, lz) [m], positive.
    """
    cells = _cells_tuple(cells, "box_tet_mesh")
    size = _vector3(size, "size", "box_tet_mesh", positive=True)
    origin = _vector3(origin, "origin", "box_tet_mesh", positive=False)
    vertices = _grid_corners(cells, size / np.array(cells), origin)
    cubes = _cube_origins(cells)
    local = []
    for axes in itertools.permutations(range(3)):
        path = [np.zeros(3, dtype=np.int64)]
        for axis in axes:
            path.append(path[-1] + np.eye(3, dtype=np.int64)[axis])
        local.append(path)
    local = np.array(local)  # (6 tets, 4 corners, 3) unit-cube offsets
    ijk = cubes[:, None, None, :] + local[None, :, :, :]
    tets = _corner_index(cells, ijk[..., 0], ijk[..., 1], ijk[..., 2]).reshape(-1, 4)
    return TetMesh(vertices, _oriented(vertices, tets), name=name)


def bcc_tet_mesh(cells, spacing, *, origin=(0.0, 0.0, 0.0), name: str = "bcc") -> TetMesh:
    """Body-centred cubic tet mesh of the box [origin, origin + spacing * cells] [m].

    Nodes are the cube corners followed by the cube centres (centre of cube (i, j, k) has index
    corner_count + i + nx * (j + ny * k)). Each face shared by two cubes gives 4 tets (both centres plus one
    edge of the face each); each box-boundary face gives the pyramid (centre, face) split into 2 tets along
    the face diagonal through the face's lowest-index corner, so the mesh fills the box exactly.
    cells: (nx, ny, nz) positive integers. spacing: cube edge [m], positive.
    """
    cells = _cells_tuple(cells, "bcc_tet_mesh")
    if (not isinstance(spacing, numbers.Real) or isinstance(spacing, bool)
            or not np.isfinite(spacing) or spacing <= 0):
        raise ValueError(f"bcc_tet_mesh: spacing must be a finite number > 0 [m], got {spacing!r}")
    origin = _vector3(origin, "origin", "bcc_tet_mesh", positive=False)
    nx, ny, nz = cells
    step = np.full(3, float(spacing))
    corners = _grid_corners(cells, step, origin)
    cubes = _cube_origins(cells)
    centre_index = len(corners) + np.arange(len(cubes)).reshape(nz, ny, nx)
    vertices = np.concatenate([corners, origin + (cubes + 0.5) * step])
    tets = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        unit = np.eye(3, dtype=np.int64)
        # Square face of cube `c` on its +axis side, corners in cyclic order around the face.
        square = np.array([np.zeros(3, dtype=np.int64), unit[u], unit[u] + unit[v], unit[v]]) + unit[axis]
        for side in (0, 1):
            # side 1 looks at each cube's +axis face, side 0 at its -axis face (only used on the box boundary).
            offsets = square if side else square - unit[axis]
            face_ijk = cubes[:, None, :] + offsets[None, :, :]
            face = _corner_index(cells, face_ijk[..., 0], face_ijk[..., 1], face_ijk[..., 2])
            centre = centre_index[cubes[:, 2], cubes[:, 1], cubes[:, 0]]
            neighbour = cubes[:, axis] + (1 if side else -1)
            interior = (neighbour >= 0) & (neighbour < cells[axis])
            if side:
                other = cubes[interior].copy()
                other[:, axis] += 1
                other_centre = centre_index[other[:, 2], other[:, 1], other[:, 0]]
                for edge in range(4):
                    tets.append(np.stack([centre[interior], other_centre,
                                          face[interior, edge], face[interior, (edge + 1) % 4]], axis=1))
            boundary = ~interior
            # face[:, 0] is the square's lowest-index corner, so the split diagonal is 0-2 on every face.
            f = face[boundary]
            c = centre[boundary]
            tets.append(np.stack([c, f[:, 0], f[:, 1], f[:, 2]], axis=1))
            tets.append(np.stack([c, f[:, 0], f[:, 2], f[:, 3]], axis=1))
    tets = np.concatenate(tets)
    return TetMesh(vertices, _oriented(vertices, tets), name=name)


def implicit_tet_mesh(inside, lower, upper, spacing, *, name: str = "implicit") -> TetMesh:
    """The tets of a BCC lattice over the box [lower, upper] [m] whose centroids satisfy ``inside``.

    inside: callable taking points (N, 3) [m] and returning a boolean array (N,). spacing: lattice cube edge
    [m]. The elements keep the BCC quality (dihedrals of 60 and 90 degrees inside); the boundary is a
    staircase at the lattice scale and features thinner than about ``spacing`` are lost. Vertices used by no
    kept tet are dropped. A surface-conforming mesher (isosurface stuffing) replaces this for production
    characters; this one builds test bodies and the demo figure.
    """
    lower = _vector3(lower, "lower", "implicit_tet_mesh", positive=False)
    upper = _vector3(upper, "upper", "implicit_tet_mesh", positive=False)
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"implicit_tet_mesh: spacing must be a finite number > 0 [m], got {spacing!r}")
    if not (upper > lower).all():
        raise ValueError(f"implicit_tet_mesh: upper {upper.tolist()} must exceed lower {lower.tolist()}")
    cells = tuple(int(np.ceil(e / spacing)) for e in (upper - lower))
    lattice = bcc_tet_mesh(cells, float(spacing), origin=tuple(lower))
    centroids = lattice.vertices[lattice.tets].mean(axis=1)
    keep = np.asarray(inside(centroids), dtype=bool)
    if keep.shape != (lattice.tet_count,):
        raise ValueError(f"implicit_tet_mesh: inside() returned shape {keep.shape}, expected "
                         f"({lattice.tet_count},) booleans")
    if not keep.any():
        raise ValueError(f"implicit_tet_mesh {name!r}: no lattice tet lies inside the shape at spacing "
                         f"{spacing} m; use a smaller spacing or check the bounds")
    tets = lattice.tets[keep]
    used, compact = np.unique(tets, return_inverse=True)
    return TetMesh(lattice.vertices[used], compact.reshape(tets.shape), name=name)
