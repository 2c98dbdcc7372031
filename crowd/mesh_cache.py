"""On-disk cache of character tet meshes (:func:`fem.meshing.mesh_surface`), keyed by the inputs' hash.

One ``.npz`` per entry, named ``<name>-<key>.npz`` with key = sha256 of the surface arrays (shapes, dtypes
and bytes), the edge length and :data:`MESHER_VERSION`, so a changed surface, setting or mesher never reads a
stale mesh. The file holds the tet vertices and tets, the embedding and the report; it is written to a
temporary file in the same folder and renamed over the target, so readers never see half a file. A file that
cannot be read back (truncated, corrupt, from another layout) is re-made with a warning.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from pathlib import Path

import numpy as np

from fem.mesh import TetMesh
from fem.meshing import MeshReport, SurfaceMeshing, mesh_surface

from .npz_store import atomic_savez, entry_name

#: Bump when the mesher's output for the same input changes (stuffing rules, warp alphas, embedding).
MESHER_VERSION = "stuffing-1"


def cache_key(vertices, faces, *, edge_length: float | None) -> str:
    """Hex sha256 of the surface arrays, the edge length and MESHER_VERSION."""
    digest = hashlib.sha256()
    for array in (np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64)):
        digest.update(repr(array.shape).encode())
        digest.update(array.tobytes())
    digest.update(repr(None if edge_length is None else float(edge_length)).encode())
    digest.update(MESHER_VERSION.encode())
    return digest.hexdigest()


def _save(path: Path, meshing: SurfaceMeshing, key: str) -> None:
    atomic_savez(path, key=np.array(key), vertices=meshing.mesh.vertices, tets=meshing.mesh.tets,
                 surface_tets=meshing.surface_tets, surface_weights=meshing.surface_weights,
                 report=np.array(json.dumps(dataclasses.asdict(meshing.report))))


def _load(path: Path, key: str, name: str) -> SurfaceMeshing:
    with np.load(path, allow_pickle=False) as data:
        if str(data["key"]) != key:
            raise ValueError("key mismatch")
        mesh = TetMesh(data["vertices"], data["tets"], name=name)
        report = MeshReport(**json.loads(str(data["report"])))
        surface_tets = np.array(data["surface_tets"], dtype=np.int64)
        surface_weights = np.array(data["surface_weights"], dtype=np.float64)
    if surface_weights.shape != (len(surface_tets), 4) or (surface_tets >= mesh.tet_count).any():
        raise ValueError("embedding does not match the mesh")
    return SurfaceMeshing(mesh=mesh, surface_tets=surface_tets, surface_weights=surface_weights,
                          report=dataclasses.replace(report, name=name))


def cached_mesh_surface(vertices, faces, *, edge_length: float | None = None, name: str,
                        cache_dir) -> SurfaceMeshing:
    """:func:`fem.meshing.mesh_surface`, read from ``cache_dir`` when the same inputs were meshed before.

    cache_dir: folder (created when missing). The returned report is the one of the run that made the entry
    (its times are that run's).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    key = cache_key(vertices, faces, edge_length=edge_length)
    folder = Path(cache_dir)
    path = folder / entry_name(name, key)
    if path.is_file():
        try:
            return _load(path, key, name)
        except Exception as exc:  # np.load raises zipfile, OS, value and key errors for damaged files
            warnings.warn(f"mesh cache {path}: cannot read ({type(exc).__name__}: {exc}); re-meshing",
                          RuntimeWarning, stacklevel=2)
    meshing = mesh_surface(vertices, faces, edge_length=edge_length, name=name)
    folder.mkdir(parents=True, exist_ok=True)
    _save(path, meshing, key)
    return meshing
