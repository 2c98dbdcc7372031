"""Tet mesh files through meshio: gmsh ``.msh`` (2.2 and 4.1), VTK ``.vtu``, medit ``.mesh`` and the rest.

Only the ``tetra`` cells of a file are used; other cell blocks (surface triangles, lines) are ignored. Cell
data is returned and written for the tet block only. Writes go to a temporary file in the target folder that
replaces the target at the end, so an interrupted write never leaves a half-written mesh behind.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import uuid
from pathlib import Path

import meshio
import numpy as np

from .mesh import TetMesh, tet_signed_volumes

log = logging.getLogger("fem.mesh_io")

#: A mesh whose boundary encloses a volume differing from the sum of its tets' volumes by more than this
#: fraction is tangled (tets overlap or fold through each other).
TANGLE_TOLERANCE = 1e-6

_EXPECTED = "expected a complete tet mesh file (gmsh .msh 2.2/4.1, VTK .vtu, medit .mesh; truncated or corrupt?)"


def _read_meshio(path: Path) -> meshio.Mesh:
    if not path.is_file():
        raise ValueError(f"{path}: cannot read tet mesh: file not found")
    # meshio prints a failed reader's message on stdout and then calls sys.exit(1) (its VTU and medit
    # readers, on truncated or empty files): keep both out of the caller's process and report the file.
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            return meshio.read(path)
    except SystemExit:
        detail = " ".join(printed.getvalue().split()) or "meshio could not parse it"
        raise ValueError(f"{path}: cannot read tet mesh ({detail}); {_EXPECTED}") from None
    except Exception as exc:  # meshio's readers raise anything from ReadError to UnicodeDecodeError
        raise ValueError(f"{path}: cannot read tet mesh ({type(exc).__name__}: {exc}); {_EXPECTED}") from exc


def _check_orientation(path: Path, raw_points: np.ndarray, raw_tets: np.ndarray, mesh: TetMesh) -> None:
    """Reject a tangled mesh (tets that overlap: its boundary encloses less than its tets add up to) naming
    the inverted tets; warn when some tets came negatively oriented and were reoriented."""
    if not mesh.reoriented_count:
        return
    signed = tet_signed_volumes(raw_points, raw_tets)
    inverted = np.flatnonzero(signed < 0.0)
    faces = mesh.vertices[mesh.boundary_faces]
    enclosed = float(np.einsum("ij,ij->i", faces[:, 0], np.cross(faces[:, 1], faces[:, 2])).sum() / 6.0)
    total = mesh.total_volume
    worst = inverted[np.argsort(signed[inverted])[:3]]
    listed = ", ".join(f"tets[{int(i)}] ({signed[i]:.3g} m^3)" for i in worst)
    if abs(enclosed - total) > TANGLE_TOLERANCE * total:
        raise ValueError(f"{path}: the tet mesh is tangled: {inverted.size} of {mesh.tet_count} tets are "
                         f"inverted ({listed}) and the tets add up to {total:.6g} m^3 while the boundary encloses "
                         f"{enclosed:.6g} m^3; expected positively oriented tets that do not overlap (remesh it)")
    if inverted.size < mesh.tet_count:
        log.warning("%s: %d of %d tets had negative orientation (first %s) and were reoriented; the mesh is "
                    "not tangled", path, inverted.size, mesh.tet_count, listed)


def read_tet_mesh_with_data(path, *, name: str | None = None) -> tuple[TetMesh, dict[str, np.ndarray],
                                                                       dict[str, np.ndarray]]:
    """Read a tet mesh file with its data: (mesh, point_data, cell_data).

    point_data: name -> array with first dimension vertex_count. cell_data: name -> array with first
    dimension tet_count, the tet rows only (several tetra blocks are concatenated in file order). gmsh files
    add meshio's "gmsh:*" tag arrays; medit files carry only "medit:ref". name defaults to the file stem.
    Raises ValueError naming the path when the file is missing, unreadable (truncated, corrupt, empty), has
    no tetra cells, has points that are not 3D or holds an invalid mesh (non-finite points, repeated or
    out-of-range indices, zero-volume tets, tangled tets); negatively oriented tets of an untangled mesh are
    reoriented, with a warning when only some were.
    """
    path = Path(path)
    raw = _read_meshio(path)
    blocks = [i_block for i_block, block in enumerate(raw.cells) if block.type == "tetra"]
    if not blocks:
        found = sorted({block.type for block in raw.cells})
        raise ValueError(f"{path}: cannot read tet mesh: no 'tetra' cells, found {found or 'no cells'}")
    points = np.asarray(raw.points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must have shape (vertex_count, 3), got {points.shape}")
    tets = np.concatenate([raw.cells[i_block].data for i_block in blocks])
    try:
        mesh = TetMesh(points, tets, name=path.stem if name is None else name)
        _check_orientation(path, np.asarray(points, np.float64), tets, mesh)
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: {exc}") from None
    point_data = {key: np.asarray(value) for key, value in raw.point_data.items()}
    cell_data = {key: np.concatenate([np.asarray(value[i_block]) for i_block in blocks])
                 for key, value in raw.cell_data.items()}
    return mesh, point_data, cell_data


def read_tet_mesh(path, *, name: str | None = None) -> TetMesh:
    """Read a tet mesh file (any meshio format with tetra cells); name defaults to the file stem."""
    return read_tet_mesh_with_data(path, name=name)[0]


def _data_arrays(data, count: int, field: str, path: Path) -> dict[str, np.ndarray]:
    arrays = {}
    for key, value in (data or {}).items():
        array = np.asarray(value)
        if array.ndim == 0 or array.shape[0] != count:
            raise ValueError(f"{path}: {field}[{key!r}] must have first dimension {count}, "
                             f"got shape {array.shape}")
        arrays[str(key)] = array
    return arrays


def _gmsh_ascii_safe(array: np.ndarray) -> np.ndarray:
    # meshio 5.3's ASCII gmsh writer formats values with repr(), which under numpy 2 gives "np.float64(...)"
    # and an unreadable file; Python floats repr as plain, round-trip-exact numbers.
    return np.asarray(array, dtype=np.float64).astype(object)


def write_tet_mesh(path, mesh: TetMesh, *, positions=None, point_data=None, cell_data=None) -> None:
    """Write ``mesh`` to ``path``; the format follows the extension (``.msh`` is gmsh 4.1 ASCII).

    positions: vertex positions [m], shape (vertex_count, 3); defaults to the rest vertices. point_data:
    name -> array with first dimension vertex_count. cell_data: name -> array with first dimension tet_count.
    gmsh stores data as float64 with 1, 3 or 9 components; medit keeps at most one integer cell array.
    """
    path = Path(path)
    points = mesh.vertices if positions is None else np.asarray(positions, dtype=np.float64)
    if points.shape != mesh.vertices.shape:
        raise ValueError(f"{path}: positions must have shape {mesh.vertices.shape}, got {points.shape}")
    point_arrays = _data_arrays(point_data, mesh.vertex_count, "point_data", path)
    cell_arrays = _data_arrays(cell_data, mesh.tet_count, "cell_data", path)
    options = {}
    if path.suffix.lower() == ".msh":
        options = {"file_format": "gmsh", "binary": False}
        point_arrays = {key: _gmsh_ascii_safe(value) for key, value in point_arrays.items()}
        cell_arrays = {key: _gmsh_ascii_safe(value) for key, value in cell_arrays.items()}
    raw = meshio.Mesh(np.array(points), [("tetra", np.array(mesh.tets))], point_data=point_arrays,
                      cell_data={key: [value] for key, value in cell_arrays.items()})
    # Same folder so os.replace is an atomic rename; same suffix so meshio picks the format from it.
    temporary = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp{path.suffix}")
    try:
        meshio.write(temporary, raw, **options)
        os.replace(temporary, path)
    except Exception as exc:
        temporary.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise
        raise ValueError(f"{path}: cannot write tet mesh: {exc}") from exc
