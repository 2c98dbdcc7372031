"""Bad scene files through ``crowd validate`` (and ``crowd run`` where a mistake is only visible once the shot
is built): a non-zero exit, one line naming the file, the key path and what was expected, no traceback, and
nothing written."""

import pytest

from crowd.config import ConfigError
from crowd.cli import main

from .conftest import assert_user_error, cli, scene_text

CHARACTER = '[[character]]\nname = "a"\ncycle = "sway"\n'

# (case, TOML after the [defaults] table, fragments the one-line error must hold)
CASES = [
    ("unknown key", '[shot]\nfpss = 24\n' + CHARACTER, ["shot.fpss", "unknown key", "expected one of", "fps"]),
    ("unknown table", '[solvr]\ncfl = 0.5\n' + CHARACTER, ["solvr", "unknown key"]),
    ("misspelt character key", CHARACTER + 'postion = [0, 0, 0]\n', ["character[0].postion", "unknown key"]),
    ("wrong type", '[shot]\nfps = "24"\n' + CHARACTER, ["shot.fps", "expected a number", "'24'"]),
    ("wrong type array", CHARACTER + 'position = [0, 0]\n', ["character[0].position", "array of 3 finite"]),
    ("boolean for a number", CHARACTER + 'scale = true\n', ["character[0].scale", "expected a number"]),
    ("out of range", CHARACTER + 'scale = -1\n', ["character[0].scale", "expected a value > 0"]),
    ("poisson ratio 0.5", CHARACTER + 'poisson_ratio = 0.5\n', ["character[0].poisson_ratio", "< 0.5"]),
    ("NaN", CHARACTER + 'offset = nan\n', ["character[0].offset", "finite"]),
    ("Inf", CHARACTER + 'position = [inf, 0, 0]\n', ["character[0].position", "finite"]),
    ("frame range reversed", '[shot]\nframe_start = 10\nframe_end = 5\n' + CHARACTER,
     ["shot.frame_end", "expected frame_end > frame_start"]),
    ("zero threads", '[solver]\nthreads = 0\n' + CHARACTER, ["solver.threads", ">= 1"]),
    ("absurd speed", CHARACTER + 'velocity = [1e9, 0, 0]\n', ["character[0].velocity", "<= 100 m/s"]),
    ("absurd gravity", '[solver]\ngravity = [0, -1e12, 0]\n' + CHARACTER, ["solver.gravity", "<= 1000"]),
    ("absurd stiffness", CHARACTER + 'youngs_modulus = 1e300\n', ["character[0].youngs_modulus", "<="]),
    ("absurd density", CHARACTER + 'density = 1e-9\n', ["character[0].density", ">= 1"]),
    ("huge layout", '[[layout]]\nkind = "grid"\ncount = 100000000\n', ["layout[0].count", "<= 10000"]),
    ("crowded scatter", '[[layout]]\nkind = "scatter"\ncount = 50\nregion = [0, 0, 1, 1]\n',
     ["layout[0]", "placed only", "enlarge the region"]),
    ("duplicate names", CHARACTER + CHARACTER, ["character.name", "'a'", "more than one"]),
    ("unknown cycle", '[[character]]\ncycle = "nope"\n', ["cycle 'nope'", "cycles: sway"]),
    ("missing library", '[[character]]\ncycle = "sway"\nasset = "no_such_folder"\n',
     ["asset 'no_such_folder'", "not found"]),
    ("missing mesh collider", CHARACTER + '[[collider]]\nkind = "mesh"\nfile = "nope.obj"\n',
     ["collider[0].file", "'nope.obj' not found"]),
    ("bad paint brush", CHARACTER + '[character.paint.youngs_modulus]\nbrushes = [{shape = "blob"}]\n',
     ["character[0].paint.youngs_modulus.brushes[0]", "required"]),
    ("collider keys mismatch", CHARACTER + '[[collider]]\nkind = "plane"\nmotion = {times = [0, 1], '
     'translations = [[0, 0, 0]]}\n', ["collider[0].motion.translations", "expected 2 keys"]),
    ("overlapping placements", CHARACTER + '[[character]]\nname = "b"\ncycle = "sway"\nposition = [0.05, 0, 0]\n',
     ["'b' and 'a' overlap at the first frame", "inside", "position"]),
    ("overlapping ring", '[[layout]]\nkind = "ring"\ncount = 3\nradius = 0.15\n',
     ["overlap at the first frame", "radius"]),
    ("invalid TOML", '[[character]\n', ["not valid TOML", "line"]),
]


def _base(blob_library, mesh_cache):
    return f'[solver]\ncache = "{mesh_cache}"\n[defaults]\nasset = "{blob_library}"\n'


@pytest.mark.parametrize("case, body, fragments", CASES, ids=[c[0] for c in CASES])
def test_bad_scene_is_one_clear_line(case, body, fragments, blob_library, mesh_cache, tmp_path, capsys):
    head = _base(blob_library, mesh_cache)
    if body.startswith("[solver]"):  # merge into the one [solver] table
        head = head.replace("[solver]\n", body.split("\n", 1)[0] + "\n" + body.split("\n", 2)[1] + "\n", 1)
        body = body.split("\n", 2)[2]
    path = tmp_path / "scene.toml"
    path.write_text(head + body)
    status, out, err = cli(capsys, "validate", path)
    line = assert_user_error(status, err, str(path), *fragments)
    assert line.startswith("crowd validate: error: ")
    assert list(tmp_path.iterdir()) == [path]  # nothing written next to it


def test_binary_and_missing_scene_files(tmp_path, capsys):
    junk = tmp_path / "junk.toml"
    junk.write_bytes(bytes(range(256)))
    assert_user_error(*cli(capsys, "validate", junk)[::2], str(junk), "not valid TOML")
    assert_user_error(*cli(capsys, "validate", tmp_path / "none.toml")[::2], "none.toml", "not found")
    assert_user_error(*cli(capsys, "run", tmp_path / "none.toml")[::2], "none.toml", "not found")


def test_debug_shows_the_traceback(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text('[shot]\nfpss = 24\n')
    with pytest.raises(ConfigError, match="shot.fpss"):
        main(["--debug", "validate", str(path)])


def test_cycle_rate_differing_from_the_shot_is_fine(blob_library, mesh_cache, tmp_path, capsys):
    """Cycles are sampled by time: a 24 fps cycle in a 30 fps shot is not an error."""
    path = tmp_path / "scene.toml"
    path.write_text(_base(blob_library, mesh_cache) + '[shot]\nfps = 30\n' + CHARACTER)
    status, out, err = cli(capsys, "validate", path)
    assert status == 0 and "valid: 1 characters" in out and "30 fps" in out


def test_run_refuses_overlap_and_existing_outputs_before_writing(blob_library, mesh_cache, tmp_path, capsys,
                                                                 taichi_f64):
    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(blob_library, mesh_cache, character_extra="") +
                     '[[character]]\nname = "b"\ncycle = "sway"\nposition = [0.1, 0, 0]\n')
    out = tmp_path / "out"
    assert_user_error(*cli(capsys, "run", scene, "-o", out)[::2], "overlap at the first frame", "'blob'", "'b'", str(scene))
    assert not out.exists()  # refused before the output folder was made
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "shot.h5").write_text("an earlier run")
    scene.write_text(scene_text(blob_library, mesh_cache))
    assert_user_error(*cli(capsys, "run", scene, "-o", taken)[::2], str(taken), "already holds files",
                      "--overwrite")
    assert (taken / "shot.h5").read_text() == "an earlier run"
    below_a_file = tmp_path / "a_file"
    below_a_file.write_text("")
    status, _, err = cli(capsys, "run", scene, "-o", below_a_file / "out")
    assert_user_error(status, err, str(below_a_file))
    assert not below_a_file.read_text()


def test_unwritable_output_folder(blob_library, mesh_cache, tmp_path, capsys, monkeypatch, taichi_f64):
    """Permissions cannot be tested by chmod here (the suite may run as root): os.access says no instead."""
    import os

    from crowd import outputs

    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(blob_library, mesh_cache))
    locked = tmp_path / "locked"
    real_access = os.access
    monkeypatch.setattr(outputs.os, "access", lambda path, mode: False if str(path) == str(locked) else
                        real_access(path, mode))
    assert_user_error(*cli(capsys, "run", scene, "-o", locked)[::2], str(locked), "not writable")
    assert list(locked.iterdir()) == []


def test_asset_cache_below_a_file(blob_library, tmp_path, capsys):
    (tmp_path / "a_file").write_text("")
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[solver]\ncache = "a_file/cache"\n[defaults]\nasset = "{blob_library}"\n' + CHARACTER)
    for command in ("validate", "run"):
        assert_user_error(*cli(capsys, command, scene)[::2], str(scene), "solver.cache", "a_file is a file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "scene.toml"]
