"""Character assets for crowd shots: a cycle library, its tet-meshed rest surface, and extended cycles.

An asset is named in a scene by ``builtin:<variant>`` (the built-in character, generated and cached on first
use) or by a library folder (``cycles.CycleLibrary`` layout: a rest surface, cycles, an optional manifest).
Its rest surface is tet-meshed once (cached on disk by :mod:`crowd.mesh_cache`) and every cycle a shot uses
is extended to the tets once (:class:`AssetCycle`), shared by all instances of that asset.

Extended cycles are cached on disk too (``<cache>/cycles``), keyed by the content of everything they are
computed from (:func:`cycle_key`: the tet mesh, the surface embedding, the cycle's frames, fps and loop flag,
the log clamp and :data:`EXTENSION_VERSION`), so a re-run with changed materials, paint, gains, offsets or
colliders re-meshes and re-extends nothing, and a changed cycle or mesh never reads a stale entry.

Instances may be scaled and mirrored (x -> -x) without re-meshing or re-extending: the P1 Laplacian is
invariant under mirroring and scales with length, so the harmonic extension of a transformed animation is
the transformed extension, and the rest stretch of a uniformly scaled pose is unchanged (mirrored: M Fp M).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fem.mesh import TetMesh
from fem.mesh import determinants
from fem.rest_state import rest_stretch_inverse

from .character import Character, embedded_character
from .npz_store import atomic_savez, content_key, entry_name

MIRROR = np.diag([-1.0, 1.0, 1.0])


@dataclass(eq=False)
class Asset:
    """A loaded asset: its key (as written in the scene), cycle library and simulation character."""

    key: str
    library: object
    character: Character
    _cycles: dict
    cache_dir: Path | None = None  # where extended cycles are cached (None: computed every time)

    def cycle(self, name: str, *, log_clamp: float = math.log(2.0)) -> "AssetCycle":
        """The extended cycle ``name`` (computed once per asset, read from the cycle cache when current)."""
        if name not in self._cycles:
            cycle = self.library.cycle(name)
            if self.cache_dir is None:
                self._cycles[name] = AssetCycle.compute(self.character, cycle, log_clamp=log_clamp)
            else:
                self._cycles[name] = cached_asset_cycle(self.character, cycle, log_clamp=log_clamp,
                                                        cache_dir=self.cache_dir)
        return self._cycles[name]


#: Bump when the extension of a cycle to the tets changes for the same inputs (MLS weights, rest stretch,
#: clamping): cached extended cycles of other versions are then never read.
EXTENSION_VERSION = "extend-1"


@dataclass(eq=False)
class AssetCycle:
    """One cycle extended to the asset's tets, in the cycle's own frame.

    surface_frames: the cycle's surface points [m] (frame_count, surface_count, 3). tet_frames: tet vertex
    targets [m] (frame_count, vertex_count, 3). rest_stretch: Fp^-1 per frame (frame_count, tet_count, 3, 3).
    inverted_tets: most tets found inverted in one frame (they keep Fp = I).
    """

    name: str
    fps: float
    loop: bool
    surface_frames: np.ndarray
    tet_frames: np.ndarray
    rest_stretch: np.ndarray
    inverted_tets: int

    @classmethod
    def compute(cls, character: Character, cycle, *, log_clamp: float) -> "AssetCycle":
        """Extend ``cycle`` (a :class:`cycles.Cycle` of the character's surface) to its tets."""
        from .targeting import TargetTrack

        track = TargetTrack(character, cycle.frames, fps=cycle.fps, loop=cycle.loop, log_clamp=log_clamp)
        stretch, inverted = [], 0
        for frame in track.tet_frames:
            values, count = rest_stretch_inverse(character.mesh, frame, log_clamp=log_clamp)
            stretch.append(values)
            inverted = max(inverted, count)
        return cls(name=cycle.name, fps=float(cycle.fps), loop=bool(cycle.loop),
                   surface_frames=track.surface_frames, tet_frames=track.tet_frames,
                   rest_stretch=np.stack(stretch), inverted_tets=int(inverted))

    @property
    def duration(self) -> float:
        return (len(self.tet_frames) - (0 if self.loop else 1)) / self.fps


def cycle_key(character: Character, cycle, *, log_clamp: float) -> str:
    """The content key of an extended cycle: sha256 over the tet mesh, the surface correspondence, the
    cycle's frames, fps and loop flag, the log clamp and :data:`EXTENSION_VERSION` (not the names)."""
    mesh = character.mesh
    correspondence = ((character.surface_vertices,) if character.conforming
                      else (character.surface_tets, character.surface_weights))
    return content_key(EXTENSION_VERSION, np.asarray(mesh.vertices, dtype=np.float64),
                       np.asarray(mesh.tets, dtype=np.int64), np.asarray(character.rest_surface, np.float64),
                       *(np.asarray(a) for a in correspondence),
                       np.asarray(cycle.frames, dtype=np.float64), float(cycle.fps), bool(cycle.loop),
                       float(log_clamp))


#: What an entry stores (the surface frames are the cycle's own, read from the library).
CYCLE_ARRAYS = ("tet_frames", "rest_stretch")


def cached_asset_cycle(character: Character, cycle, *, log_clamp: float, cache_dir) -> AssetCycle:
    """:meth:`AssetCycle.compute`, read from ``cache_dir`` when the same inputs were extended before.

    An entry that cannot be read back (truncated, corrupt, another layout) is computed again with a warning;
    an entry is never half written (:func:`crowd.npz_store.atomic_savez`).
    """
    key = cycle_key(character, cycle, log_clamp=log_clamp)
    path = Path(cache_dir) / entry_name(f"{character.name}-{cycle.name}", key)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["key"]) != key:
                    raise ValueError("key mismatch")
                arrays = {name: np.array(data[name], dtype=np.float64) for name in CYCLE_ARRAYS}
                inverted = int(data["inverted_tets"])
            frames = len(cycle.frames)
            if (arrays["tet_frames"].shape != (frames, character.mesh.vertex_count, 3)
                    or arrays["rest_stretch"].shape != (frames, character.mesh.tet_count, 3, 3)):
                raise ValueError("arrays do not match the mesh and the cycle")
            # What the shot blends every substep without checking again (Control.set_rest_stretch_inverse with
            # validate=False): finite targets and rest stretches of positive determinant, as computed.
            if not (np.isfinite(arrays["tet_frames"]).all() and np.isfinite(arrays["rest_stretch"]).all()
                    and (determinants(arrays["rest_stretch"].reshape(-1, 3, 3)) > 0.0).all()):
                raise ValueError("a value is not finite or a rest stretch is not positive")
            return AssetCycle(name=cycle.name, fps=float(cycle.fps), loop=bool(cycle.loop),
                              surface_frames=np.asarray(cycle.frames, dtype=np.float64),
                              tet_frames=arrays["tet_frames"], rest_stretch=arrays["rest_stretch"],
                              inverted_tets=inverted)
        except Exception as exc:  # noqa: BLE001 - np.load raises zipfile, OS, value and key errors
            warnings.warn(f"cycle cache {path}: cannot read ({type(exc).__name__}: {exc}); extending again",
                          RuntimeWarning, stacklevel=2)
    extended = AssetCycle.compute(character, cycle, log_clamp=log_clamp)
    atomic_savez(path, key=np.array(key), inverted_tets=np.array(extended.inverted_tets),
                 **{name: getattr(extended, name) for name in CYCLE_ARRAYS})
    return extended


def transformed_character(base: Character, *, scale: float = 1.0, mirror: bool = False,
                          name: str | None = None) -> Character:
    """``base`` scaled about the origin and optionally mirrored in x, sharing its extension's factorisation.

    Mirroring reverses orientation, so two corners of every tet (and their embedding weights) and the
    surface triangles' winding are swapped to keep everything positive and outward.
    """
    if not (math.isfinite(scale) and scale > 0.0):
        raise ValueError(f"scale: expected a finite factor > 0, got {scale!r}")
    linear = scale * (MIRROR if mirror else np.eye(3))
    mesh = base.mesh
    tets = mesh.tets[:, [0, 2, 1, 3]] if mirror else mesh.tets
    new_mesh = TetMesh(mesh.vertices @ linear.T, tets, name=name or base.name)
    weights = base.surface_weights
    if weights is not None and mirror:
        weights = weights[:, [0, 2, 1, 3]]
    faces = base.surface_faces[:, ::-1] if mirror else base.surface_faces
    return Character(name=name or base.name, mesh=new_mesh, surface_faces=np.ascontiguousarray(faces),
                     rest_surface=base.rest_surface @ linear.T, surface_vertices=base.surface_vertices,
                     surface_tets=base.surface_tets, surface_weights=weights, surface_data=base.surface_data,
                     source=base.source)


def load_asset(key: str, *, edge_length: float | None, cache_dir, where: str = "asset", base=None) -> Asset:
    """Open the asset ``key``: "builtin:<variant>" or a library folder (relative to ``base``, the scene's
    folder, when given); mesh its rest surface (cached)."""
    from cycles import BUILTIN_VARIANTS, CycleLibrary, builtin_library

    cache_dir = Path(cache_dir)
    if key.startswith("builtin:"):
        variant = key.split(":", 1)[1]
        if variant not in BUILTIN_VARIANTS:
            raise ValueError(f"{where}: unknown built-in variant {variant!r} (expected one of "
                             f"{', '.join('builtin:' + v for v in BUILTIN_VARIANTS)})")
        library = builtin_library(cache_dir / "libraries", variant=variant)
        name = f"builtin_{variant}"
    else:
        folder = Path(key)
        if base is not None and not folder.is_absolute():
            folder = Path(base) / folder
        if not folder.is_dir():
            raise FileNotFoundError(f"{where}: library folder {key!r} not found")
        library = CycleLibrary.open(folder)
        name = folder.name
    character = embedded_character(library.rest_vertices, library.rest_faces, edge_length=edge_length, name=name,
                                   cache_dir=cache_dir / "meshes", source=key)
    return Asset(key=key, library=library, character=character, _cycles={}, cache_dir=cache_dir / "cycles")
