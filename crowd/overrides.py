"""Per-character overrides: ``[[override]]`` tables that change some characters after the layouts expand.

An animator's note from dailies names characters ("crowd_03 is too stiff"), including the ones a layout
generated. An override selects characters by name or shell pattern (``characters = ["crowd_03", "crowd_1*"]``)
and sets any character setting (material, damping, targeting gains, paint, orientation, ...) and the
per-character keys ``cycle``, ``offset``, ``speed``, ``position``, ``heading`` and ``velocity``. Overrides
apply in file order, later ones winning, to explicit and generated characters alike, before cycles are
chosen; an override's ``paint`` replaces the brushes of the parameters it paints and keeps the others'; every pattern must match at least one character, so a typo is an error, not a silent no-op.

Nothing an override does not touch is recomputed: meshes and extended cycles are content-hashed on disk
(:mod:`crowd.mesh_cache`, :func:`crowd.assets.cached_asset_cycle`), so a material or gain change reuses both.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from dataclasses import dataclass

from .config import ConfigError, Table

#: Keys of an override that set CharacterConfig fields directly (the rest are CharacterSettings keys).
CHARACTER_KEYS = ("cycle", "offset", "speed", "position", "heading", "velocity")


@dataclass(frozen=True)
class OverrideConfig:
    """One ``[[override]]``: the patterns it selects and the values it sets.

    patterns: character names or fnmatch patterns. settings: ((CharacterSettings field, value), ...).
    character: ((CharacterConfig field, value), ...). where: the table's place in the file, for errors.
    """

    patterns: tuple
    settings: tuple = ()
    character: tuple = ()
    where: str = "override"


def parse_override(t: Table, index: int) -> OverrideConfig:
    """Validate one ``[[override]]`` table (the settings keys with the same rules as ``[defaults]``)."""
    from .scene import MAX_SPEED, CharacterSettings, _settings

    patterns = t.strings("characters", None)
    if not patterns:
        raise t.error("characters", "expected a non-empty array of character names or patterns (e.g. "
                                    "[\"crowd_03\", \"crowd_1*\"])")
    fields = {f.name for f in dataclasses.fields(CharacterSettings)}
    given = [key for key in t.data if key in fields]
    parsed = _settings(t, CharacterSettings())
    settings = tuple((key, getattr(parsed, key)) for key in sorted(given))
    character = []
    if t.has("cycle"):
        character.append(("cycle", t.string("cycle")))
    if t.has("offset"):
        character.append(("offset", t.number("offset")))
    if t.has("speed"):
        character.append(("speed", t.number("speed", exclusive_minimum=0.0)))
    for key in ("position", "velocity"):
        if t.has(key):
            character.append((key, t.vector(key)))
    speed = math.hypot(*dict(character).get("velocity", (0.0, 0.0, 0.0)))
    if speed > MAX_SPEED:
        raise t.error("velocity", f"expected a speed <= {MAX_SPEED:g} m/s, got {speed:.4g} m/s (lengths are metres)")
    if t.has("heading"):
        character.append(("heading", t.number("heading")))
    t.finish()
    if not settings and not character:
        raise t.error(None, "sets nothing: expected at least one character setting or one of "
                            f"{', '.join(CHARACTER_KEYS)}")
    return OverrideConfig(patterns=tuple(patterns), settings=settings, character=tuple(character),
                          where=t.where())


def apply_overrides(configs: list, overrides, *, where: str) -> list:
    """The character configs with every override applied in order; raises ConfigError for a pattern that
    matches no character (naming the override and the characters there are)."""
    configs = list(configs)
    names = [c.name for c in configs]
    for override in overrides:
        selected = set()
        for pattern in override.patterns:
            matched = fnmatch.filter(names, pattern)
            if not matched:
                shown = ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")
                raise ConfigError(f"{where}: {override.where}.characters: {pattern!r} matches no character "
                                  f"(the shot has {shown})")
            selected.update(matched)
        for i, config in enumerate(configs):
            if config.name in selected:
                values = dict(override.settings)
                if "paint" in values:  # per parameter: the override's brushes replace that parameter's only
                    values["paint"] = tuple(sorted({**dict(config.settings.paint), **dict(values["paint"])}.items()))
                settings = dataclasses.replace(config.settings, **values)
                configs[i] = dataclasses.replace(config, settings=settings, **dict(override.character))
    return configs
