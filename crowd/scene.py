"""Scene files (TOML) -> validated, frozen config objects; layouts expanded into characters.

The reference of every table and key is ``docs/scenes.md``. :func:`read_scene` parses and validates a file
(every error names the file and the key path); :func:`resolve_scene` expands the layouts with their seeds
into explicit characters, so the resolved scene (written next to the outputs as JSON) reproduces the shot.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .config import ConfigError, Table, check_folder_path

MODES = ("crowd", "secondary")
ORIENTATIONS = ("full", "yaw")
LAYOUT_KINDS = ("grid", "scatter", "ring", "polyline")
COLLIDER_KINDS = ("plane", "box", "sphere", "capsule", "mesh")
#: Plausibility bounds (documented in docs/scenes.md and docs/reliability.md): values beyond them are typos or
#: unit mistakes that would make a shot hang (a stiffness or a density that needs billions of substeps) or
#: blow up, so they are refused with the field named.
MAX_SPEED = 100.0  # [m/s] initial velocity of a character
MAX_GRAVITY = 1000.0  # [m/s^2], about 100 g
MAX_YOUNGS_MODULUS = 1e10  # [Pa] (wood; flesh is 1e4..1e6)
DENSITY_RANGE = (1.0, 1e5)  # [kg/m^3] (foam .. twice osmium)
MAX_LAYOUT_COUNT = 10000  # characters per layout

PAINTABLE = ("youngs_modulus", "poisson_ratio", "density", "hardening_strain", "hardening_factor", "damping",
             "rest_weight", "target_stiffness", "target_damping")


@dataclass(frozen=True)
class ShotConfig:
    name: str = "shot"
    fps: float = 24.0
    frame_start: int = 1
    frame_end: int = 48
    seed: int = 0

    @property
    def frame_count(self) -> int:
        return self.frame_end - self.frame_start + 1


@dataclass(frozen=True)
class SolverConfig:
    arch: str = "cpu"
    precision: str = "f64"
    threads: int | None = None
    cfl: float = 0.5
    max_strain_per_step: float = 0.1
    gravity: tuple = (0.0, -9.81, 0.0)
    contact: bool = True
    contact_friction: float = 0.4
    cache: str = ".crowd-cache"


@dataclass(frozen=True)
class CharacterSettings:
    """Per-character physics and targeting (defaults come from the scene's [defaults] table)."""

    asset: str = "builtin:round"
    edge_length: float | None = 0.09
    mode: str = "crowd"
    orientation: str = "full"
    # Stiff enough to stand: in crowd mode targeting exerts no net force, so the flesh carries the weight.
    youngs_modulus: float = 1e5
    poisson_ratio: float = 0.3
    density: float = 1000.0
    hardening_strain: float = 0.3
    hardening_factor: float = 1.5
    damping: float = 0.01
    target_stiffness: float = 900.0
    target_damping: float = 30.0
    rest_state: bool = True
    drive_stiffness: float = 0.0
    drive_damping: float = 0.0
    volume: bool = False  # nodal volume projection (Irving 2007), fem.volume
    paint: tuple = ()  # ((parameter, (Brush, ...)), ...)


@dataclass(frozen=True)
class CharacterConfig:
    name: str
    settings: CharacterSettings
    cycle: str | None = None
    tags: tuple = ()
    exclude_tags: tuple = ()
    offset: float = 0.0
    speed: float = 1.0
    mirror: bool = False
    scale: float = 1.0
    position: tuple = (0.0, 0.0, 0.0)
    heading: float = 0.0  # [deg] about +y
    velocity: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LayoutConfig:
    kind: str
    count: int
    settings: CharacterSettings
    seed: int = 0
    name: str = "layout"
    center: tuple = (0.0, 0.0, 0.0)
    spacing: float = 1.0  # grid
    columns: int | None = None  # grid
    region: tuple = (-2.0, -2.0, 2.0, 2.0)  # scatter: x0, z0, x1, z1
    min_spacing: float = 0.8  # scatter
    radius: float = 2.0  # ring
    facing: str = "in"  # ring: in, out, tangent
    points: tuple = ()  # polyline: ((x, y, z), ...)
    assets: tuple = ()  # chosen per character with the seed; default the settings' asset
    tags: tuple = ()
    exclude_tags: tuple = ()
    offset_range: tuple = (0.0, 0.0)
    speed_range: tuple = (1.0, 1.0)
    scale_range: tuple = (1.0, 1.0)
    heading_jitter: float = 0.0  # [deg]
    mirror_chance: float = 0.0


@dataclass(frozen=True)
class ColliderConfig:
    kind: str
    friction: float = 0.5
    thickness: float = 0.0
    parameters: tuple = ()  # ((key, value), ...): point/normal, half_extents, radius, half_length, file
    times: tuple = ()
    translations: tuple = ()
    rotations: tuple = ()  # ((axis_x, axis_y, axis_z, angle_deg), ...)

    def parameter(self, key, default=None):
        return dict(self.parameters).get(key, default)


@dataclass(frozen=True)
class OutputConfig:
    folder: str = "out/shot"
    obj: bool = False
    checkpoint_every: int = 10  # frames between solver checkpoints in shot.h5 (0: none)


@dataclass(frozen=True)
class Scene:
    path: str
    shot: ShotConfig
    solver: SolverConfig
    characters: tuple
    layouts: tuple
    colliders: tuple
    output: OutputConfig
    overrides: tuple = ()  # crowd.overrides.OverrideConfig, applied after the layouts expand


def _settings(table: Table | None, base: CharacterSettings) -> CharacterSettings:
    """CharacterSettings from a table's keys over ``base`` (reads only the settings keys)."""
    if table is None:
        return base
    t = table
    paint = base.paint
    paint_table = t.table("paint")
    if paint_table is not None:
        paint = tuple((name, _brushes(paint_table, name)) for name in sorted(paint_table.data))
        for name in paint_table.data:
            if name not in PAINTABLE:
                raise paint_table.error(name, f"not a paintable parameter (expected one of {', '.join(PAINTABLE)})")
    edge = t.number("edge_length", None, exclusive_minimum=0.0)
    return CharacterSettings(
        asset=t.string("asset", base.asset),
        edge_length=base.edge_length if edge is None else edge,
        mode=t.string("mode", base.mode, choices=MODES),
        orientation=t.string("orientation", base.orientation, choices=ORIENTATIONS),
        youngs_modulus=t.number("youngs_modulus", base.youngs_modulus, exclusive_minimum=0.0,
                                maximum=MAX_YOUNGS_MODULUS),
        poisson_ratio=t.number("poisson_ratio", base.poisson_ratio, exclusive_minimum=-1.0, exclusive_maximum=0.5),
        density=t.number("density", base.density, minimum=DENSITY_RANGE[0], maximum=DENSITY_RANGE[1]),
        hardening_strain=t.number("hardening_strain", base.hardening_strain, exclusive_minimum=0.0),
        hardening_factor=t.number("hardening_factor", base.hardening_factor, minimum=1.0),
        damping=t.number("damping", base.damping, minimum=0.0),
        target_stiffness=t.number("target_stiffness", base.target_stiffness, minimum=0.0),
        target_damping=t.number("target_damping", base.target_damping, minimum=0.0),
        rest_state=t.boolean("rest_state", base.rest_state),
        drive_stiffness=t.number("drive_stiffness", base.drive_stiffness, minimum=0.0),
        drive_damping=t.number("drive_damping", base.drive_damping, minimum=0.0),
        volume=t.boolean("volume", base.volume), paint=paint)


def _brushes(paint_table: Table, name: str) -> tuple:
    from fem.paint import brush_from_dict

    sub = paint_table.table(name)
    raw = sub.raw("brushes", [])
    if not isinstance(raw, list):
        raise sub.error("brushes", "expected an array of brush tables")
    sub.finish()
    return tuple(brush_from_dict(b, where=sub.where(f"brushes[{i}]")) for i, b in enumerate(raw))


def _character(t: Table, defaults: CharacterSettings, index: int) -> CharacterConfig:
    name = t.string("name", f"character{index}")
    position = t.vector("position", (0.0, 0.0, 0.0))
    config = CharacterConfig(
        name=name, settings=_settings(t, defaults), cycle=t.string("cycle"), tags=t.strings("tags", ()),
        exclude_tags=t.strings("exclude_tags", ()), offset=t.number("offset", 0.0),
        speed=t.number("speed", 1.0, exclusive_minimum=0.0), mirror=t.boolean("mirror", False),
        scale=t.number("scale", 1.0, exclusive_minimum=0.0), position=position,
        heading=t.number("heading", 0.0), velocity=t.vector("velocity", (0.0, 0.0, 0.0)))
    speed = math.hypot(*config.velocity)
    if speed > MAX_SPEED:
        raise t.error("velocity", f"expected a speed <= {MAX_SPEED:g} m/s, got {speed:.4g} m/s (lengths are metres)")
    t.finish()
    return config


def _range(t: Table, key: str, default: tuple, minimum=None) -> tuple:
    value = t.vector(key, default, length=2)
    if value[0] > value[1]:
        raise t.error(key, f"expected [low, high] with low <= high, got {list(value)}")
    if minimum is not None and value[0] < minimum:
        raise t.error(key, f"expected values >= {minimum}, got {list(value)}")
    return value


def _layout(t: Table, defaults: CharacterSettings, index: int) -> LayoutConfig:
    kind = t.string("kind", required=True, choices=LAYOUT_KINDS)
    config = LayoutConfig(
        kind=kind, count=t.number("count", required=True, integer=True, minimum=1,
                                  maximum=MAX_LAYOUT_COUNT), settings=_settings(t, defaults),
        seed=t.number("seed", 0, integer=True), name=t.string("name", f"layout{index}"),
        center=t.vector("center", (0.0, 0.0, 0.0)), spacing=t.number("spacing", 1.0, exclusive_minimum=0.0),
        columns=t.number("columns", None, integer=True, minimum=1),
        region=t.vector("region", (-2.0, -2.0, 2.0, 2.0), length=4),
        min_spacing=t.number("min_spacing", 0.8, exclusive_minimum=0.0),
        radius=t.number("radius", 2.0, exclusive_minimum=0.0),
        facing=t.string("facing", "in", choices=("in", "out", "tangent")),
        points=t.vectors("points", length=3) or (), assets=t.strings("assets", ()), tags=t.strings("tags", ()),
        exclude_tags=t.strings("exclude_tags", ()), offset_range=_range(t, "offset_range", (0.0, 0.0)),
        speed_range=_range(t, "speed_range", (1.0, 1.0), minimum=1e-6),
        scale_range=_range(t, "scale_range", (1.0, 1.0), minimum=1e-6),
        heading_jitter=t.number("heading_jitter", 0.0, minimum=0.0),
        mirror_chance=t.number("mirror_chance", 0.0, minimum=0.0, maximum=1.0))
    region = config.region
    if kind == "scatter" and not (region[0] < region[2] and region[1] < region[3]):
        raise t.error("region", f"expected [x0, z0, x1, z1] with x0 < x1 and z0 < z1, got {list(region)}")
    if kind == "polyline" and len(config.points) < 2:
        raise t.error("points", "a polyline layout needs at least 2 points")
    t.finish()
    return config


def _collider(t: Table) -> ColliderConfig:
    kind = t.string("kind", required=True, choices=COLLIDER_KINDS)
    parameters = []
    if kind == "plane":
        parameters += [("point", t.vector("point", (0.0, 0.0, 0.0))), ("normal", t.vector("normal", (0.0, 1.0, 0.0)))]
        if math.hypot(*dict(parameters)["normal"]) == 0.0:
            raise t.error("normal", "expected a non-zero vector")
    elif kind == "box":
        parameters.append(("half_extents", t.vector("half_extents", required=True)))
        if min(dict(parameters)["half_extents"]) <= 0.0:
            raise t.error("half_extents", "expected three half extents > 0 [m]")
    elif kind == "sphere":
        parameters.append(("radius", t.number("radius", required=True, exclusive_minimum=0.0)))
    elif kind == "capsule":
        parameters += [("radius", t.number("radius", required=True, exclusive_minimum=0.0)),
                       ("half_length", t.number("half_length", required=True, minimum=0.0))]
    else:
        parameters.append(("file", t.string("file", required=True)))
    motion = t.table("motion")
    times, translations, rotations = (0.0,), ((0.0, 0.0, 0.0),), ((0.0, 1.0, 0.0, 0.0),)
    if motion is not None:
        times = motion.vector("times", length=len(motion.data.get("times", [])) or 1, required=True)
        if any(b <= a for a, b in zip(times, times[1:])):
            raise motion.error("times", f"expected strictly increasing times [s], got {list(times)}")
        translations = motion.vectors("translations", length=3) or ((0.0, 0.0, 0.0),) * len(times)
        rotations = motion.vectors("rotations", length=4) or ((0.0, 1.0, 0.0, 0.0),) * len(times)
        for key, keys in (("translations", translations), ("rotations", rotations)):
            if len(keys) != len(times):
                raise motion.error(key, f"expected {len(times)} keys (one per time), got {len(keys)}")
        for i, r in enumerate(rotations):
            if math.hypot(*r[:3]) == 0.0:
                raise motion.error(f"rotations[{i}]", "the axis [x, y, z] of [x, y, z, degrees] must be non-zero")
        motion.finish()
    config = ColliderConfig(kind=kind, friction=t.number("friction", 0.5, minimum=0.0),
                            thickness=t.number("thickness", 0.0, minimum=0.0), parameters=tuple(parameters),
                            times=tuple(times), translations=tuple(translations), rotations=tuple(rotations))
    t.finish()
    return config


def parse_scene(data: dict, *, path="scene") -> Scene:
    """Validate a parsed TOML document into a :class:`Scene` (relative paths stay as written)."""
    root = Table(path, data)
    shot_t = root.table("shot") or Table(path, {}, "shot")
    shot = ShotConfig(name=shot_t.string("name", "shot"), fps=shot_t.number("fps", 24.0, exclusive_minimum=0.0),
                      frame_start=shot_t.number("frame_start", 1, integer=True),
                      frame_end=shot_t.number("frame_end", 48, integer=True),
                      seed=shot_t.number("seed", 0, integer=True))
    if shot.frame_end < shot.frame_start + 1:
        raise shot_t.error("frame_end", f"expected frame_end > frame_start = {shot.frame_start} (the range is "
                                        f"inclusive and needs two frames), got {shot.frame_end}")
    shot_t.finish()
    solver_t = root.table("solver") or Table(path, {}, "solver")
    solver = SolverConfig(
        arch=solver_t.string("arch", "cpu", choices=("cpu", "cuda")),
        precision=solver_t.string("precision", "f64", choices=("f32", "f64")),
        threads=solver_t.number("threads", None, integer=True, minimum=1),
        cfl=solver_t.number("cfl", 0.5, exclusive_minimum=0.0, maximum=0.9),
        max_strain_per_step=solver_t.number("max_strain_per_step", 0.1, exclusive_minimum=0.0),
        gravity=solver_t.vector("gravity", (0.0, -9.81, 0.0)), contact=solver_t.boolean("contact", True),
        contact_friction=solver_t.number("contact_friction", 0.4, minimum=0.0),
        cache=solver_t.string("cache", ".crowd-cache"))
    if math.hypot(*solver.gravity) > MAX_GRAVITY:
        raise solver_t.error("gravity", f"expected a magnitude <= {MAX_GRAVITY:g} m/s^2, got "
                                        f"{math.hypot(*solver.gravity):.4g} (Earth's is 9.81)")
    solver_t.finish()
    defaults_t = root.table("defaults")
    defaults = _settings(defaults_t, CharacterSettings())
    if defaults_t is not None:
        defaults_t.finish()
    characters = tuple(_character(t, defaults, i) for i, t in enumerate(root.tables("character")))
    layouts = tuple(_layout(t, defaults, i) for i, t in enumerate(root.tables("layout")))
    colliders = tuple(_collider(t) for t in root.tables("collider"))
    output_t = root.table("output") or Table(path, {}, "output")
    output = OutputConfig(folder=output_t.string("folder", f"out/{shot.name}"), obj=output_t.boolean("obj", False),
                          checkpoint_every=output_t.number("checkpoint_every", 10, minimum=0, integer=True))
    output_t.finish()
    from .overrides import parse_override

    overrides = tuple(parse_override(t, i) for i, t in enumerate(root.tables("override")))
    root.finish()
    if not characters and not layouts:
        raise ConfigError(f"{path}: the scene has no [[character]] and no [[layout]]; expected at least one")
    names = [c.name for c in characters]
    duplicate = sorted({n for n in names if names.count(n) > 1})
    if duplicate:
        raise ConfigError(f"{path}: character.name: {duplicate[0]!r} is used by more than one character")
    return Scene(path=str(path), shot=shot, solver=solver, characters=characters, layouts=layouts,
                 colliders=colliders, output=output, overrides=overrides)


def read_scene(path) -> Scene:
    """Read and validate a scene file; raises FileNotFoundError or :class:`ConfigError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: scene file not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    scene = parse_scene(data, path=path)
    check_folder_path(path.parent / scene.solver.cache, f"{path}: solver.cache")
    for i, collider in enumerate(scene.colliders):
        file = collider.parameter("file")
        if file is not None and not (path.parent / file).is_file():
            raise ConfigError(f"{path}: collider[{i}].file: {file!r} not found (looked for {path.parent / file}; "
                              f"relative paths are relative to the scene file)")
    return scene


def scene_to_json(scene: Scene) -> dict:
    """The scene as plain JSON data (brushes as their fields), for the resolved config next to the outputs."""
    def convert(value):
        if dataclasses.is_dataclass(value):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (tuple, list)):
            return [convert(v) for v in value]
        return value

    return convert(scene)


__all__ = ["CharacterConfig", "CharacterSettings", "ColliderConfig", "ConfigError", "LayoutConfig",
           "OutputConfig", "Scene", "ShotConfig", "SolverConfig", "parse_scene", "read_scene",
           "scene_to_json"]
