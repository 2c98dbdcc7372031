"""Scene files: every kind of mistake is named with the file and key path; `crowd run` and `validate`."""

import re

import numpy as np
import pytest

from crowd.cli import main
from crowd.config import ConfigError
from crowd.scene import read_scene

from .shot_assets import write_blob_library

GOOD = """
[shot]
name = "ring"
frame_end = 3
seed = 5

[solver]
gravity = [0.0, 0.0, 0.0]

[defaults]
asset = "blob"
edge_length = 0.12

[[character]]
name = "pushed"
cycle = "sway"
position = [0.0, 0.0, -1.2]
velocity = [0.0, 0.0, 1.0]

[[layout]]
kind = "ring"
count = 3
radius = 1.0
offset_range = [0.0, 1.0]
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scenes")
    write_blob_library(folder / "blob")
    (folder / "good.toml").write_text(GOOD)
    return folder


@pytest.mark.parametrize("change, message", [
    (("seed = 5", "seed = 5\nsed = 3"), r"shot\.sed: unknown key"),
    (("frame_end = 3", 'frame_end = "3"'), r"shot\.frame_end: expected an integer, got a string"),
    (("frame_end = 3", "frame_end = 1"), r"shot\.frame_end: expected frame_end > frame_start"),
    (("radius = 1.0", "radius = -1.0"), r"layout\[0\]\.radius: expected a value > 0"),
    (('kind = "ring"', 'kind = "spiral"'), r"layout\[0\]\.kind: expected one of 'grid', 'scatter'"),
    (('name = "pushed"', 'name = "pushed"\nmode = "ragdoll"'), r"character\[0\]\.mode: expected one of"),
    (("velocity = [0.0, 0.0, 1.0]", "velocity = [0.0, 1.0]"), r"character\[0\]\.velocity: expected an array of 3"),
    (('asset = "blob"', 'asset = "missing_folder"'), "library folder not found"),
    (('cycle = "sway"', 'cycle = "walk"'), r"cycle 'walk' is not in blob"),
    (('asset = "blob"', 'asset = "builtin:giant"'), "unknown built-in variant"),
    (("[[layout]]", '[[character]]\nname = "pushed"\n\n[[layout]]'), "'pushed' is used by more than one"),
    (("[solver]", "[solver\n"), "not valid TOML"),
])
def test_scene_mistakes_are_named(folder, change, message, capsys):
    path = folder / "bad.toml"
    path.write_text(GOOD.replace(*change, 1))
    status = main(["validate", str(path)])
    err = capsys.readouterr().err
    assert status == 2, err
    assert str(path) in err and re.search(message, err), err
    assert "Traceback" not in err


def test_validate_and_resolve_a_good_scene(folder, capsys):
    assert main(["validate", str(folder / "good.toml")]) == 0
    assert "valid: 4 characters" in capsys.readouterr().out
    scene = read_scene(folder / "good.toml")
    assert scene.layouts[0].count == 3 and scene.characters[0].velocity == (0.0, 0.0, 1.0)
    with pytest.raises(FileNotFoundError, match="scene file not found"):
        read_scene(folder / "nope.toml")
    with pytest.raises(ConfigError, match="has no"):
        from crowd.scene import parse_scene

        parse_scene({"shot": {}}, path="empty.toml")


def test_crowd_run_writes_the_shot_cache(folder, tmp_path, capsys, taichi_f64):
    from crowd.shot_cache import read_shot_cache

    out = tmp_path / "ring"
    status = main(["run", str(folder / "good.toml"), "-o", str(out), "--threads", "2"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "crowd run: ring: 4 characters" in captured.out
    cache = read_shot_cache(out / "shot.h5")
    assert cache["complete"] and cache["frames_done"] == 3
    assert sorted(cache["characters"]) == ["layout0_00", "layout0_01", "layout0_02", "pushed"]
    pushed = cache["characters"]["pushed"]
    assert pushed["points"].shape[0] == 3 and np.isfinite(pushed["points"]).all()
    # The pushed character moves toward the ring at about 1 m/s.
    assert pushed["centroid"][-1, 2] - pushed["centroid"][0, 2] == pytest.approx(2 / 24.0, rel=0.05)
    assert (out / "scene.resolved.json").is_file() and (out / "summary.json").is_file()
    assert main(["run", str(folder / "good.toml"), "-o", str(out)]) == 2  # exists: needs --overwrite
    assert main(["run", str(folder / "good.toml"), "-o", str(out), "--frame-end", "9"]) == 2


def test_crowd_check_reports_animation_penetrations(folder, capsys):
    """Kinematic check: two creatures placed 0.3 m apart (radius 0.2) overlap; one sunk 5 cm into the ground
    penetrates the plane; no simulation runs."""
    (folder / "overlap.toml").write_text(
        '[shot]\nframe_end = 3\n[defaults]\nasset = "blob"\n'
        '[[character]]\nname = "a"\ncycle = "sway"\n'
        '[[character]]\nname = "b"\ncycle = "sway"\nposition = [0.3, -0.05, 0.0]\n'
        '[[collider]]\nkind = "plane"\n')
    assert main(["check", str(folder / "overlap.toml")]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines()[1:]]
    assert any(r[1] == "a" and r[2] == "b" for r in rows) and any(r[1] == "b" and r[2] == "a" for r in rows)
    sunk = [r for r in rows if r[1] == "b" and r[2] == "collider"]
    assert len(sunk) == 3 and all(abs(float(r[-1]) - 0.05) < 0.01 for r in sunk)
    assert not any(r[1] == "a" and r[2] == "collider" for r in rows)
    assert main(["check", str(folder / "good.toml"), "--frame-end", "2"]) == 0


def test_crowd_layout_writes_a_valid_reproducible_scene(folder, tmp_path, capsys):
    out = tmp_path / "shot.toml"
    args = ["layout", "--library", str(folder / "blob"), "--library", "builtin:round", "--count", "9",
            "--layout", "scatter", "--seed", "7", "-o", str(out)]
    assert main(args) == 0
    assert "9 characters" in capsys.readouterr().out
    scene = read_scene(out)
    (layout,) = scene.layouts
    assert layout.count == 9 and layout.assets == (str(folder / "blob"), "builtin:round")
    assert scene.colliders[0].kind == "plane"
    first = out.read_text()
    assert main(args) == 2 and "--overwrite" in capsys.readouterr().err  # kept
    assert main(args + ["--overwrite"]) == 0 and out.read_text() == first  # same seed, same file
    from crowd.resolve import check_scene

    positions = np.array([c.position for c in check_scene(scene)])
    gaps = np.linalg.norm(positions[:, None, [0, 2]] - positions[None, :, [0, 2]], axis=2) + np.eye(9) * 9
    assert gaps.min() >= 1.0  # the scatter's minimum spacing
    assert main(["layout", "--library", "builtin:round", "--count", "0", "-o", str(tmp_path / "x.toml")]) == 2


def test_crowd_info_lists_versions_and_builtins(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "taichi 1.7.4" in out and "builtin:round" in out and "idle" in out


@pytest.mark.parametrize("inside_out", [False, True])
def test_mesh_collider_surfaces_are_wound_outward(tmp_path, caplog, inside_out):
    """A [[collider]] kind = "mesh" file stored inside out is flipped with a warning naming it, so the box's
    centre is inside the collider (negative signed distance) either way; an outward file is used as stored."""
    import logging
    from types import SimpleNamespace

    import trimesh

    from crowd.outputs import write_obj
    from crowd.resolve import build_colliders
    from crowd.scene import ColliderConfig
    from cycles.surface import signed_volume

    box = trimesh.creation.box(extents=(0.4, 0.2, 0.6))
    faces = np.asarray(box.faces)[:, ::-1] if inside_out else np.asarray(box.faces)
    write_obj(tmp_path / "prop.obj", np.asarray(box.vertices), faces)
    config = ColliderConfig(kind="mesh", parameters=(("file", "prop.obj"),), times=(0.0,),
                            translations=((0.0, 0.0, 0.0),), rotations=((0.0, 1.0, 0.0, 0.0),))
    with caplog.at_level(logging.WARNING, logger="crowd.resolve"):
        (collider,) = build_colliders(SimpleNamespace(colliders=(config,), path=str(tmp_path / "scene.toml")))
    assert signed_volume(collider.vertices, collider.faces) == pytest.approx(0.4 * 0.2 * 0.6)
    sdf, _ = collider._local_sdf(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]))
    assert sdf[0] == pytest.approx(-0.1, abs=1e-9) and sdf[1] == pytest.approx(0.2, abs=1e-9)
    messages = [r.getMessage() for r in caplog.records]
    if inside_out:
        assert len(messages) == 1 and "prop.obj: the collider surface is inside out" in messages[0]
        assert "flipped the orientation of all 12 faces" in messages[0]
    else:
        assert messages == [] and np.array_equal(collider.faces, box.faces)
