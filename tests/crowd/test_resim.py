"""Partial re-sims (``crowd run --from-frame N``): from the checkpoint at or before frame N with the scene as
edited now. Unchanged settings reproduce the cache bit for bit; a changed setting leaves the frames up to the
checkpoint untouched and, after it, changes only the character it belongs to (the other is out of contact);
the cache records which take wrote which frame."""

import json

import numpy as np
import pytest

from crowd.shot_cache import read_shot_cache

from .shot_assets import write_blob_library

SCENE = """
[shot]
name = "resim"
frame_end = 9

[solver]
precision = "f64"
cache = "{cache}"

[defaults]
asset = "{asset}"
edge_length = 0.12

[[character]]
name = "a"
cycle = "sway"

[[character]]
name = "b"
cycle = "sway"
offset = 0.2
position = [2.0, 0.0, 0.0]
target_stiffness = {stiffness}

[output]
checkpoint_every = 3
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory, taichi_f64):
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    folder = tmp_path_factory.mktemp("resim")
    write_blob_library(folder / "blob")

    def scene(stiffness=900.0, name="scene"):
        path = folder / f"{name}.toml"
        path.write_text(SCENE.format(cache=folder / "cache", asset=folder / "blob", stiffness=stiffness))
        return read_scene(path)

    run_shot(scene(), folder / "reference")
    return folder, scene


def _copy(folder, name):
    out = folder / name
    out.mkdir()
    (out / "shot.h5").write_bytes((folder / "reference" / "shot.h5").read_bytes())
    return out


def test_unchanged_resim_reproduces_the_cache_bit_for_bit(setup):
    from crowd.shot import run_shot

    folder, scene = setup
    out = _copy(folder, "same")
    summary = run_shot(scene(), out, from_frame=7)
    assert summary["take"] == 2 and summary["resumed_after_frame"] == 7
    ref, new = read_shot_cache(folder / "reference" / "shot.h5"), read_shot_cache(out / "shot.h5")
    assert new["complete"] and new["frames_done"] == ref["frames_done"] == 9
    for name in ("a", "b"):
        assert np.array_equal(ref["characters"][name]["points"], new["characters"][name]["points"])
    # frames 1..7 (indices 0..6) are take 1's, frames 8 and 9 take 2's
    assert list(new["frames"]["take"]) == [1] * 7 + [2] * 2
    assert [t["take"] for t in new["takes"]] == [1, 2] and new["takes"][1]["first_frame"] == 8
    assert new["takes"][0]["config_hash"] == new["takes"][1]["config_hash"] == new["config_hash"]


def test_changed_setting_changes_only_its_character_after_the_checkpoint(setup):
    from crowd.shot import run_shot

    folder, scene = setup
    out = _copy(folder, "stiffer")
    edited = scene(stiffness=100.0, name="edited")
    summary = run_shot(edited, out, from_frame=5)  # the checkpoint after frame 4 (index 3)
    assert summary["resumed_after_frame"] == 4
    ref, new = read_shot_cache(folder / "reference" / "shot.h5"), read_shot_cache(out / "shot.h5")
    kept, redone = slice(0, 4), slice(4, None)
    for name in ("a", "b"):
        assert np.array_equal(ref["characters"][name]["points"][kept], new["characters"][name]["points"][kept])
    # the untouched character is bit for bit the same (out of contact, and the substeps did not change) ...
    assert np.array_equal(ref["frames"]["substeps"], new["frames"]["substeps"])
    assert np.array_equal(ref["characters"]["a"]["points"], new["characters"]["a"]["points"])
    # ... the edited one follows its animation more loosely from then on
    diff = np.abs(ref["characters"]["b"]["points"][redone] - new["characters"]["b"]["points"][redone]).max(axis=(1, 2))
    assert (diff > 1e-6).all(), diff
    assert list(new["frames"]["take"]) == [1] * 4 + [2] * 5
    assert new["takes"][1]["config_hash"] != new["takes"][0]["config_hash"] == ref["config_hash"]
    assert json.loads((out / "scene.resolved.json").read_text())["resolved_characters"][1]["name"] == "b"
    assert new["takes"][1]["scene"]["path"].endswith("edited.toml")


def test_resim_refuses_other_characters_and_frames_without_a_checkpoint(setup, tmp_path):
    from crowd.scene import parse_scene
    from crowd.shot import run_shot

    folder, scene = setup
    out = _copy(folder, "refused")
    before = (out / "shot.h5").read_bytes()
    data = {"shot": {"name": "resim", "frame_end": 9}, "solver": {"precision": "f64", "cache": str(folder / "cache")},
            "defaults": {"asset": str(folder / "blob"), "edge_length": 0.12},
            "character": [{"name": "a", "cycle": "sway"}], "output": {"checkpoint_every": 3}}
    with pytest.raises(ValueError, match="characters"):
        run_shot(parse_scene(data, path=folder / "one.toml"), out, from_frame=5)
    with pytest.raises(ValueError, match="no checkpoint at or before"):
        run_shot(scene(), out, from_frame=3)
    with pytest.raises(ValueError, match="expected a frame in 1..9"):
        run_shot(scene(), out, from_frame=12)
    assert (out / "shot.h5").read_bytes() == before  # a refused re-sim leaves the cache as it was


OVERRIDE = """
[[override]]
characters = ["b"]
target_stiffness = 100.0
"""


def test_override_table_is_the_same_edit_and_recomputes_nothing_cached(setup, monkeypatch):
    """An ``[[override]]`` of b's stiffness re-sims exactly like editing b's own table, and reads the tet
    mesh and the extended cycle from the content-hashed caches (computing either would raise here)."""
    import crowd.assets
    import crowd.mesh_cache
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    folder, scene = setup
    edited = _copy(folder, "edited_table")
    run_shot(scene(stiffness=100.0, name="edited_table"), edited, from_frame=5)
    path = folder / "override.toml"
    path.write_text(SCENE.format(cache=folder / "cache", asset=folder / "blob", stiffness=900.0) + OVERRIDE)

    def refuse(*args, **kwargs):
        raise AssertionError("recomputed something the caches hold")

    monkeypatch.setattr(crowd.assets.AssetCycle, "compute", refuse)
    monkeypatch.setattr(crowd.mesh_cache, "mesh_surface", refuse)
    overridden = _copy(folder, "override")
    run_shot(read_scene(path), overridden, from_frame=5)
    a, b = read_shot_cache(edited / "shot.h5"), read_shot_cache(overridden / "shot.h5")
    for name in ("a", "b"):
        assert np.array_equal(a["characters"][name]["points"], b["characters"][name]["points"])
    resolved = json.loads((overridden / "scene.resolved.json").read_text())["resolved_characters"]
    assert [c["settings"]["target_stiffness"] for c in resolved] == [900.0, 100.0]
