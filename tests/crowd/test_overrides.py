"""``[[override]]`` tables: per-character settings applied after the layouts expand, by name or pattern, in
file order; every pattern must match; errors name the file, the table and what was expected."""

import pytest

from crowd.config import ConfigError
from crowd.resolve import expand_layout
from crowd.overrides import apply_overrides
from crowd.scene import CharacterSettings, parse_scene

BASE = {
    "shot": {"name": "o", "frame_end": 4, "seed": 2},
    "defaults": {"youngs_modulus": 2e5},
    "character": [{"name": "hero", "cycle": "idle"}],
    "layout": [{"kind": "grid", "name": "crowd", "count": 12, "spacing": 1.5}],
}


def _scene(*overrides):
    return parse_scene({**BASE, "override": list(overrides)}, path="shot.toml")


def _configs(scene):
    configs = list(scene.characters)
    for layout in scene.layouts:
        configs += expand_layout(layout, seed=scene.shot.seed, where="layout")
    return apply_overrides(configs, scene.overrides, where=scene.path)


def test_overrides_apply_by_name_and_pattern_in_file_order():
    scene = _scene({"characters": ["crowd_1*", "hero"], "youngs_modulus": 5e5, "target_stiffness": 50.0},
                   {"characters": "crowd_11", "youngs_modulus": 7e5, "offset": 0.25, "cycle": "wave",
                    "position": [9.0, 0.0, 1.0]})
    by_name = {c.name: c for c in _configs(scene)}
    assert len(by_name) == 13
    touched = {"hero", "crowd_10", "crowd_11"}
    for name, c in by_name.items():
        expected = 7e5 if name == "crowd_11" else 5e5 if name in touched else 2e5
        assert c.settings.youngs_modulus == expected, name
        assert c.settings.target_stiffness == (50.0 if name in touched else CharacterSettings.target_stiffness)
        # what no override names keeps the defaults' and the layout's values
        assert c.settings.poisson_ratio == CharacterSettings.poisson_ratio
    assert by_name["crowd_11"].offset == 0.25 and by_name["crowd_11"].cycle == "wave"
    assert by_name["crowd_11"].position == (9.0, 0.0, 1.0)
    unchanged = _configs(_scene())
    assert [c.position for c in _configs(scene) if c.name != "crowd_11"] == \
           [c.position for c in unchanged if c.name != "crowd_11"]


def test_override_paint_replaces_only_the_parameters_it_paints():
    brush = {"shape": "sphere", "center": [0.0, 1.0, 0.0], "radius": 0.3, "value": 0.0}
    stiff = {"shape": "box", "center": [0.0, 1.5, 0.0], "half_extents": [1.0, 0.2, 1.0], "value": 3e5}
    data = {**BASE, "layout": [{**BASE["layout"][0], "paint": {"youngs_modulus": {"brushes": [stiff]},
                                                             "rest_weight": {"brushes": [stiff | {"value": 1.0}]}}}],
            "override": [{"characters": ["crowd_00"], "paint": {"rest_weight": {"brushes": [brush]}}}]}
    by_name = {c.name: c for c in _configs(parse_scene(data, path="shot.toml"))}
    paint = dict(by_name["crowd_00"].settings.paint)
    assert sorted(paint) == ["rest_weight", "youngs_modulus"]
    assert [b.value for b in paint["rest_weight"]] == [0.0] and [b.value for b in paint["youngs_modulus"]] == [3e5]
    assert [b.value for b in dict(by_name["crowd_01"].settings.paint)["rest_weight"]] == [1.0]


@pytest.mark.parametrize("override, message", [
    ({"characters": ["crowd_99"], "damping": 0.1}, r"shot.toml: override\[0\]\.characters: 'crowd_99' matches "
                                                    r"no character \(the shot has hero, crowd_00"),
    ({"characters": ["hero"]}, r"override\[0\].*sets nothing"),
    ({"youngs_modulus": 1e5}, r"override\[0\]\.characters.*expected a non-empty array"),
    ({"characters": ["hero"], "youngs_modulus": -1.0}, r"override\[0\]\.youngs_modulus"),
    ({"characters": ["hero"], "stifness": 3.0}, r"override\[0\].*stifness"),
    ({"characters": ["hero"], "speed": 0.0}, r"override\[0\]\.speed"),
    ({"characters": ["hero"], "velocity": [0.0, 0.0, 3e4]}, r"override\[0\]\.velocity: expected a speed <= 100"),
])
def test_override_errors_name_the_table_and_what_was_expected(override, message):
    with pytest.raises(ConfigError, match=message):
        _configs(_scene(override))
