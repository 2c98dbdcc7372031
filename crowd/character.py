"""A character asset: its simulation tet mesh, its render surface, and the map between them.

Two correspondences (ARCHITECTURE.md, "Surface <-> tet correspondence"):

- conforming: a tet mesh file (``.msh``, ``.vtu``, ``.mesh``); the render surface is the mesh's boundary, its
  points are the boundary vertices in ascending tet-vertex order, so surface point ``s`` is tet vertex
  ``surface_vertices[s]``;
- embedded: a surface file (``.obj``, ``.ply``, ``.off``, ``.stl``) tet-meshed by BCC isosurface stuffing
  (:mod:`fem.meshing`, cached on disk); every surface point has barycentric weights in one tet.

Either way the animation's targets come from :attr:`Character.extension`, prefactored once, and the simulated
surface is ``surface_positions(x)``.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fem.laplace import HarmonicExtension
from fem.mesh import TetMesh

log = logging.getLogger("crowd.character")

TET_MESH_SUFFIXES = (".msh", ".vtu", ".mesh")
SURFACE_SUFFIXES = (".obj", ".ply", ".off", ".stl")

#: Largest rest extent [m] of a plausible character: smaller or larger ones are warned about, because they
#: usually mean a file in centimetres or millimetres (a 1.7 m figure is 170 or 1700 units) or in kilometres.
PLAUSIBLE_SIZE = (0.05, 20.0)

#: A surface enclosing less than this fraction of its bounding cube (signed volume / size^3) is flat: it has
#: no inside to fill with tets.
FLAT_VOLUME_FRACTION = 1e-6


@dataclass(frozen=True, eq=False)
class Character:
    """A simulation-ready character.

    mesh: the rest tet mesh [m]. surface_faces: render triangles over the surface points, shape (face_count, 3).
    rest_surface: rest surface points [m], shape (surface_count, 3). surface_vertices: tet vertex of each
    surface point (conforming), shape (surface_count,), or None. surface_tets / surface_weights: the
    embedding (embedded), shapes (surface_count,) and (surface_count, 4), or None. surface_data: per surface
    point attributes (paintable), name -> (surface_count,) or (surface_count, k). source: where it came from.
    """

    name: str
    mesh: TetMesh
    surface_faces: np.ndarray
    rest_surface: np.ndarray
    surface_vertices: np.ndarray | None = None
    surface_tets: np.ndarray | None = None
    surface_weights: np.ndarray | None = None
    surface_data: dict = field(default_factory=dict)
    source: str = ""

    @property
    def conforming(self) -> bool:
        return self.surface_vertices is not None

    @property
    def surface_count(self) -> int:
        return len(self.rest_surface)

    @property
    def size(self) -> float:
        """Largest extent of the rest surface's bounding box [m]."""
        return float(np.ptp(self.rest_surface, axis=0).max())

    @functools.cached_property
    def extension(self) -> HarmonicExtension:
        """The prefactored harmonic extension from surface displacements to tet-vertex displacements."""
        if self.conforming:
            return HarmonicExtension.conforming(self.mesh, self.surface_vertices)
        return HarmonicExtension.embedded(self.mesh, self.surface_tets, self.surface_weights)

    @functools.cached_property
    def target_extension(self):
        """The map from surface displacements to tet-vertex target displacements for animations: the
        harmonic extension for conforming characters (exact on the surface); rigid moving least squares
        (:class:`fem.mls.MLSExtension`) for embedded ones, whose limbs' rotations the harmonic extension of
        outside surface points folds into inverted tets (measured on the built-in cycles: 18,470 inverted tet
        frames harmonic, 0 MLS at 0.09 m). Painting always uses :attr:`extension` (linear)."""
        if self.conforming:
            return self.extension
        from fem.mls import MLSExtension

        return MLSExtension.embedded(self.mesh, self.rest_surface)

    def surface_positions(self, x: np.ndarray) -> np.ndarray:
        """Surface points [m], shape (surface_count, 3), of tet-vertex positions x [m], (vertex_count, 3)."""
        x = np.asarray(x, dtype=np.float64)
        if self.conforming:
            return x[self.surface_vertices]
        return np.einsum("sc,scd->sd", self.surface_weights, x[self.mesh.tets[self.surface_tets]])


def _edge_counts(faces: np.ndarray) -> np.ndarray:
    """How many faces share each undirected edge, shape (edge_count,)."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def _boundary_edge_problems(faces: np.ndarray) -> int:
    """Number of undirected edges not shared by exactly two faces (0 for a closed manifold surface)."""
    return int((_edge_counts(faces) != 2).sum())


def check_size(size: float, source: str) -> None:
    """Warn when a character's largest rest extent [m] is outside :data:`PLAUSIBLE_SIZE` (a unit mistake)."""
    low, high = PLAUSIBLE_SIZE
    if not low <= size <= high:
        hint = "centimetres or millimetres" if size > high else "kilometres, or a scale far too small"
        log.warning("%s: the character is %.4g m across (its largest rest bounding-box side); expected %g..%g m. "
                    "Is the file in %s? Lengths are metres: rescale the file (or set the character's scale)",
                    source, size, low, high, hint)


def check_surface(vertices: np.ndarray, faces: np.ndarray, source: str) -> np.ndarray:
    """Validate a character's render surface for embedding; returns its faces, flipped if inside out.

    Raises ValueError naming ``source`` for a surface that encloses no volume (flat, a line, all points in
    one plane). Warns, naming ``source``, about degenerate (zero-area) triangles, open or non-manifold edges
    (the embedded mesher fills what the generalised winding number calls inside, so such surfaces work, but
    the result is worth a look) and an inside-out surface, whose faces are flipped (as the cycle readers do).
    """
    from cycles.surface import face_areas, flipped_faces, is_inside_out, signed_volume

    size = float(np.ptp(vertices, axis=0).max())
    volume = signed_volume(vertices, faces) if size > 0.0 else 0.0
    if not abs(volume) > FLAT_VOLUME_FRACTION * size ** 3:
        raise ValueError(f"{source}: the surface encloses no volume ({volume:.3g} m^3 within a {size:.3g} m "
                         f"bounding box: flat, a line or all points in one plane); expected a closed surface "
                         f"around the character's body")
    degenerate = int((face_areas(vertices, faces) <= 1e-12 * size * size).sum())
    if degenerate:
        log.warning("%s: %d of %d triangles are degenerate (zero area or a repeated vertex)", source, degenerate,
                    len(faces))
    counts = _edge_counts(faces)
    open_edges, crowded = int((counts == 1).sum()), int((counts > 2).sum())
    if open_edges or crowded:
        log.warning("%s: the surface is not a closed manifold (%d open edges, %d edges shared by 3 or more "
                    "triangles); it is tet-meshed by its winding number, check the meshing report", source,
                    open_edges, crowded)
    if is_inside_out(vertices, faces):
        log.warning("%s: the surface is inside out (signed volume %.6g m^3); flipped the orientation of all %d "
                    "faces", source, volume, len(faces))
        return flipped_faces(faces)
    return faces


def conforming_character(mesh: TetMesh, *, point_data=None, name: str | None = None,
                         source: str = "") -> Character:
    """The conforming character of a tet mesh: its boundary is the render surface.

    Raises ValueError naming ``source`` when the mesh has no interior vertex or its boundary is not a closed
    manifold surface (conforming targets need a closed surface that holds the interior).
    """
    where = source or mesh.name
    low, high = mesh.bounds
    check_size(float((high - low).max()), where)
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    surface_vertices = np.asarray(mesh.boundary_vertices, dtype=np.int64)
    if len(surface_vertices) == mesh.vertex_count:
        raise ValueError(f"{where}: the tet mesh has no interior vertices (all {mesh.vertex_count} are on its "
                         f"surface); expected a volume mesh with vertices inside the surface (mesh it finer)")
    open_edges = _boundary_edge_problems(faces)
    if open_edges:
        raise ValueError(f"{where}: the tet mesh's boundary surface is not closed: {open_edges} edge(s) are "
                         f"not shared by exactly two boundary triangles; expected a closed manifold surface "
                         f"in conforming mode")
    remap = np.full(mesh.vertex_count, -1, dtype=np.int64)
    remap[surface_vertices] = np.arange(len(surface_vertices))
    data = {key: np.asarray(value)[surface_vertices] for key, value in (point_data or {}).items()
            if not key.startswith(("gmsh:", "medit:"))}
    return Character(name=name or mesh.name, mesh=mesh, surface_faces=remap[faces],
                     rest_surface=mesh.vertices[surface_vertices].copy(), surface_vertices=surface_vertices,
                     surface_data=data, source=source)


def embedded_character(vertices, faces, *, edge_length: float | None = None, name: str = "character",
                       cache_dir=None, source: str = "") -> Character:
    """Tet-mesh a render surface (isosurface stuffing) and embed it; cached in ``cache_dir`` when given.

    The surface is checked first (:func:`check_surface`: an inside-out one is flipped, a flat one refused)
    and its size (:func:`check_size`); meshing errors name ``source``."""
    from fem.meshing import mesh_surface

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    where = source or name
    faces = check_surface(vertices, faces, where)
    check_size(float(np.ptp(vertices, axis=0).max()), where)
    try:
        if cache_dir is not None:
            from .mesh_cache import cached_mesh_surface

            meshing = cached_mesh_surface(vertices, faces, edge_length=edge_length, name=name, cache_dir=cache_dir)
        else:
            meshing = mesh_surface(vertices, faces, edge_length=edge_length, name=name)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    log.info("%s: %s", source or name, meshing.report.format())
    return Character(name=name, mesh=meshing.mesh, surface_faces=faces, rest_surface=vertices,
                     surface_tets=np.asarray(meshing.surface_tets, dtype=np.int64),
                     surface_weights=np.asarray(meshing.surface_weights, dtype=np.float64), source=source)


def read_surface_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [m] (V, 3) float64, triangles (F, 3) int64) of a surface file, exactly as stored.

    Raises ValueError naming the file when it cannot be read (truncated, corrupt, out-of-range indices),
    holds fewer than 4 vertices or faces, or a non-finite coordinate."""
    import trimesh

    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files; name the file instead
        raise ValueError(f"{path}: not a readable surface mesh ({type(exc).__name__}: {exc}); expected a complete "
                         f"triangle surface file ({', '.join(SURFACE_SUFFIXES)}; truncated or corrupt?)") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(vertices) < 4 or len(faces) < 4:
        raise ValueError(f"{path}: expected a triangle surface with at least 4 vertices and 4 faces, got "
                         f"{len(vertices)} vertices and {len(faces)} faces")
    if not np.isfinite(vertices).all():
        i_vert = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise ValueError(f"{path}: vertex {i_vert} has a non-finite coordinate")
    return vertices, faces


def load_character(path, *, edge_length: float | None = None, cache_dir=None) -> Character:
    """Read a character: a tet mesh file (conforming) or a surface file (tet-meshed and embedded).

    edge_length: target tet edge [m] for surface files (default from the surface's size). cache_dir: where
    meshed surfaces are cached (keyed by the surface and settings). Raises FileNotFoundError for a missing
    file and ValueError naming the file for anything invalid.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: character file not found")
    suffix = path.suffix.lower()
    if suffix in TET_MESH_SUFFIXES:
        from fem.mesh_io import read_tet_mesh_with_data

        mesh, point_data, _ = read_tet_mesh_with_data(path)
        return conforming_character(mesh, point_data=point_data, name=path.stem, source=str(path))
    if suffix in SURFACE_SUFFIXES:
        vertices, faces = read_surface_file(path)
        return embedded_character(vertices, faces, edge_length=edge_length, name=path.stem,
                                  cache_dir=cache_dir, source=str(path))
    raise ValueError(f"{path}: unknown character format {suffix!r}; expected a tet mesh "
                     f"({', '.join(TET_MESH_SUFFIXES)}) or a surface ({', '.join(SURFACE_SUFFIXES)})")
