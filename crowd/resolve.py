"""From a validated scene to explicit characters and collider objects.

Layouts expand into characters with seeded variation (asset, offset, speed, scale, mirror, heading jitter);
every character without an explicit cycle gets one chosen from its asset's library by tags with a seed
derived from the shot seed and the character's index, so the resolved list is reproducible from the file.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from . import layouts
from .config import ConfigError
from .overrides import apply_overrides
from .scene import CharacterConfig, LayoutConfig, Scene

log = logging.getLogger("crowd.resolve")


def _layout_positions(layout: LayoutConfig, seed: int):
    if layout.kind == "grid":
        return layouts.grid(layout.count, spacing=layout.spacing, center=layout.center, columns=layout.columns)
    if layout.kind == "scatter":
        return layouts.scatter(layout.count, region=layout.region, min_spacing=layout.min_spacing,
                               seed=(seed, layout.seed, 1), center_y=layout.center[1])
    if layout.kind == "ring":
        return layouts.ring(layout.count, radius=layout.radius, center=layout.center, facing=layout.facing)
    return layouts.polyline(layout.count, points=layout.points)


def expand_layout(layout: LayoutConfig, *, seed: int, where: str) -> list[CharacterConfig]:
    """The characters a layout places: names ``<layout name>_<i>``, variation drawn from the seeds."""
    try:
        positions, headings = _layout_positions(layout, seed)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    rng = np.random.default_rng((seed, layout.seed, 2))
    assets = layout.assets or (layout.settings.asset,)
    out = []
    for i in range(layout.count):
        asset = assets[int(rng.integers(len(assets)))]
        offset = float(rng.uniform(*layout.offset_range))
        speed = float(rng.uniform(*layout.speed_range))
        scale = float(rng.uniform(*layout.scale_range))
        mirror = bool(rng.random() < layout.mirror_chance)
        jitter = float(rng.uniform(-layout.heading_jitter, layout.heading_jitter))
        out.append(CharacterConfig(
            name=f"{layout.name}_{i:02d}", settings=dataclasses.replace(layout.settings, asset=asset),
            tags=layout.tags, exclude_tags=layout.exclude_tags, offset=offset, speed=speed, mirror=mirror,
            scale=scale, position=tuple(float(c) for c in positions[i]), heading=float(headings[i]) + jitter))
    return out


def resolve_characters(scene: Scene, asset_getter) -> list[CharacterConfig]:
    """Explicit characters then every layout's, each with a cycle; asset_getter(key, edge_length) -> Asset."""
    configs = list(scene.characters)
    for i, layout in enumerate(scene.layouts):
        configs += expand_layout(layout, seed=scene.shot.seed, where=f"{scene.path}: layout[{i}]")
    names = [c.name for c in configs]
    duplicate = sorted({n for n in names if names.count(n) > 1})
    if duplicate:
        raise ConfigError(f"{scene.path}: character name {duplicate[0]!r} is used twice (a [[character]] and a "
                          f"layout's generated name?)")
    configs = apply_overrides(configs, scene.overrides, where=scene.path)
    resolved = []
    for index, config in enumerate(configs):
        asset = asset_getter(config.settings.asset, config.settings.edge_length)
        library = asset.library
        if config.cycle is not None:
            if config.cycle not in library.names:
                raise ConfigError(f"{scene.path}: character {config.name!r}: cycle {config.cycle!r} is not in "
                                  f"{config.settings.asset} (cycles: {', '.join(library.names)})")
            resolved.append(config)
            continue
        try:
            (cycle,) = library.choose(1, seed=(scene.shot.seed, index), tags=config.tags or None,
                                      exclude_tags=config.exclude_tags or None)
        except ValueError as exc:
            raise ConfigError(f"{scene.path}: character {config.name!r}: {exc}") from None
        resolved.append(dataclasses.replace(config, cycle=cycle))
    return resolved


def _quaternion(axis_angle) -> np.ndarray:
    axis = np.asarray(axis_angle[:3], np.float64)
    axis = axis / np.linalg.norm(axis)
    half = math.radians(axis_angle[3]) / 2.0
    return np.concatenate([[math.cos(half)], math.sin(half) * axis])


def _outward(vertices, faces, path):
    """A mesh collider's faces wound outward: an inside-out surface (cycles.surface.is_inside_out) would make
    the collider's inside its outside, so every character near it counts as penetrating; flipped, with a
    warning naming the file."""
    from cycles.surface import flipped_faces, is_inside_out, signed_volume

    if not is_inside_out(vertices, faces):
        return faces
    log.warning("%s: the collider surface is inside out (signed volume %.6g m^3); flipped the orientation of all "
                "%d faces", path, signed_volume(vertices, faces), len(faces))
    return flipped_faces(faces)


def build_colliders(scene: Scene) -> list:
    """collision objects for the scene's [[collider]] tables (mesh files read relative to the scene)."""
    from pathlib import Path

    from collision import (ColliderBox, ColliderCapsule, ColliderMesh, ColliderPlane, ColliderSphere,
                           KeyedTransform)

    out = []
    for config in scene.colliders:
        transform = KeyedTransform(config.times, config.translations,
                                   np.array([_quaternion(r) for r in config.rotations]))
        common = {"transform": transform, "friction": config.friction, "thickness": config.thickness}
        kind, p = config.kind, config.parameter
        if kind == "plane":
            out.append(ColliderPlane(point=p("point"), normal=p("normal"), **common))
        elif kind == "box":
            out.append(ColliderBox(half_extents=p("half_extents"), **common))
        elif kind == "sphere":
            out.append(ColliderSphere(radius=p("radius"), **common))
        elif kind == "capsule":
            out.append(ColliderCapsule(radius=p("radius"), half_length=p("half_length"), **common))
        else:
            from .character import read_surface_file

            path = Path(p("file"))
            if not path.is_absolute():
                path = Path(scene.path).parent / path
            vertices, faces = read_surface_file(path)
            out.append(ColliderMesh(vertices=vertices, faces=_outward(vertices, faces, path), **common))
    return out


def check_scene(scene: Scene) -> list[CharacterConfig]:
    """Everything ``crowd validate`` checks without meshing or simulating: layouts can be placed, assets
    exist (built-in variants, library folders and manifests), and every character's cycle or tags resolve.
    Returns the resolved characters; raises ConfigError / FileNotFoundError naming the file."""
    from pathlib import Path

    from cycles import BUILTIN_VARIANTS, BUILTIN_CYCLES, CycleLibrary

    libraries = {}

    class _Names:  # what resolve_characters needs of an asset, without meshing it
        def __init__(self, library):
            self.library = library

    class _BuiltinLibrary:
        names = tuple(sorted(BUILTIN_CYCLES))

        def choose(self, count, *, seed, tags=None, exclude_tags=None):
            return [self.names[0]] * count  # tags are checked when the library is generated

    def getter(key, edge_length):
        if key not in libraries:
            if key.startswith("builtin:"):
                if key.split(":", 1)[1] not in BUILTIN_VARIANTS:
                    raise ConfigError(f"{scene.path}: asset {key!r}: unknown built-in variant (expected one of "
                                      f"{', '.join('builtin:' + v for v in BUILTIN_VARIANTS)})")
                libraries[key] = _Names(_BuiltinLibrary())
            else:
                folder = Path(key)
                if not folder.is_absolute():
                    folder = Path(scene.path).parent / folder
                try:
                    libraries[key] = _Names(CycleLibrary.open(folder))
                except (FileNotFoundError, ValueError) as exc:
                    raise ConfigError(f"{scene.path}: asset {key!r}: {exc}") from None
        return libraries[key]

    return resolve_characters(scene, getter)
