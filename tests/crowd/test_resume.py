"""Checkpoints and ``crowd run --resume``: an interrupted shot (an exception, or ``kill -9`` of the process)
resumed from its last checkpoint gives the same cache, bit for bit on CPU, as a run that was never
interrupted; the cache of the killed run is readable and holds every frame it reported done."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from crowd.shot_cache import FRAME_FIELDS, read_checkpoint, read_shot_cache

from .shot_assets import write_blob_library

FRAME_END = 9  # frames 1..9: indices 0..8
CHECKPOINT_EVERY = 3

SCENE = """
[shot]
name = "resume"
frame_end = {frame_end}

[solver]
precision = "f64"
threads = 2
cache = "{cache}"

[defaults]
asset = "{asset}"
edge_length = 0.1
drive_stiffness = 2.0
drive_damping = 2.0

[[character]]
name = "standing"
cycle = "sway"

[[character]]
name = "pushed"
cycle = "sway"
offset = 0.2
position = [-0.55, 0.0, 0.0]
velocity = [1.5, 0.0, 0.0]

[[collider]]
kind = "plane"
friction = 0.6

[output]
checkpoint_every = {every}
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("resume")
    write_blob_library(folder / "blob")
    path = folder / "scene.toml"
    path.write_text(SCENE.format(frame_end=FRAME_END, cache=folder / "cache", asset=folder / "blob",
                                 every=CHECKPOINT_EVERY))
    return path


@pytest.fixture(scope="module")
def reference(scene_file, taichi_f64):
    """The uninterrupted run, in this process."""
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    out = scene_file.parent / "reference"
    summary = run_shot(read_scene(scene_file), out)
    return out / "shot.h5", summary


def _assert_same_frames(a, b, frames=None):
    """Every per-character and per-frame array equal bit for bit (wall seconds excepted)."""
    a, b = read_shot_cache(a), read_shot_cache(b)
    n = a["frames_done"] if frames is None else frames
    assert b["frames_done"] >= n
    for name, ca in a["characters"].items():
        cb = b["characters"][name]
        for key in ("points", "centroid", "local_deviation"):
            assert np.array_equal(ca[key][:n], cb[key][:n]), f"{name} {key} differ"
    for key, _ in FRAME_FIELDS:
        if key != "seconds":
            assert np.array_equal(a["frames"][key][:n], b["frames"][key][:n]), f"frames/{key} differ"


def test_reference_run_is_a_real_shot_with_checkpoints(reference):
    path, summary = reference
    shot = read_shot_cache(path)
    assert shot["complete"] and shot["frames_done"] == FRAME_END
    # checkpoints after frame indices 3 and 6 (none after the last frame: the run is complete there)
    assert shot["checkpoints"] == [3, 6]
    assert summary["contacts"] > 0  # the pushed character reaches the standing one
    assert (shot["frames"]["substeps"][1:] > 0).all() and shot["frames"]["kinetic_energy"][0] > 0.0
    checkpoint = read_checkpoint(path)
    assert checkpoint["index"] == 6 and checkpoint["x"].dtype == np.float64
    # the checkpoint's state is the state of its frame: its surface would be that frame's (the blob's tet
    # mesh is conforming: its surface vertices are tet vertices)
    centroid = shot["characters"]["standing"]["centroid"][6]
    standing = checkpoint["x"][: len(checkpoint["x"]) // 2]
    assert np.linalg.norm(standing.mean(axis=0) - centroid) < 0.05


def _run_interrupted_at_index_7(scene_file, out, monkeypatch):
    """The shot into ``out``, stopped by a simulated Ctrl-C as it writes frame index 7."""
    from crowd.scene import read_scene
    from crowd.shot import run_shot
    from crowd.shot_cache import ShotCacheWriter

    original = ShotCacheWriter.write_frame

    def crash_at_index_7(self, index, rows, frame=None):
        if index == 7:
            raise KeyboardInterrupt("simulated Ctrl-C")
        original(self, index, rows, frame)

    monkeypatch.setattr(ShotCacheWriter, "write_frame", crash_at_index_7)
    with pytest.raises(KeyboardInterrupt):
        run_shot(read_scene(scene_file), out)
    monkeypatch.setattr(ShotCacheWriter, "write_frame", original)


def test_resume_after_an_exception_reproduces_the_uninterrupted_run(scene_file, reference, monkeypatch):
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    out = scene_file.parent / "interrupted"
    _run_interrupted_at_index_7(scene_file, out, monkeypatch)
    partial = read_shot_cache(out / "shot.h5")
    assert not partial["complete"] and partial["frames_done"] == 7
    _assert_same_frames(reference[0], out / "shot.h5", frames=7)
    summary = run_shot(read_scene(scene_file), out, resume=True)
    assert summary["resumed_after_frame"] == 7  # frame 7 = index 6 (the shot starts at frame 1)
    resumed = read_shot_cache(out / "shot.h5")
    assert resumed["complete"] and resumed["frames_done"] == FRAME_END
    _assert_same_frames(reference[0], out / "shot.h5")
    ref = reference[1]
    for key in ("substeps", "contacts", "max_contact_depth", "energy"):
        assert summary[key] == ref[key], key
    assert [c["displacement"] for c in summary["per_character"]] == [c["displacement"] for c in ref["per_character"]]


def test_resume_refuses_a_changed_scene_and_a_missing_cache(scene_file, reference, tmp_path):
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    with pytest.raises(FileNotFoundError, match="no shot cache to resume"):
        run_shot(read_scene(scene_file), tmp_path / "nothing", resume=True)
    changed = scene_file.parent / "changed.toml"
    changed.write_text(scene_file.read_text().replace("friction = 0.6", "friction = 0.3"))
    out = tmp_path / "copy"
    out.mkdir()
    (out / "shot.h5").write_bytes(reference[0].read_bytes())
    with pytest.raises(ValueError, match="scene differs"):
        run_shot(read_scene(changed), out, resume=True)
    with pytest.raises(ValueError, match="frames 1..9"):
        run_shot(read_scene(scene_file), out, resume=True, frame_end=5)
    with pytest.raises(ValueError, match="choose one"):
        run_shot(read_scene(scene_file), out, resume=True, overwrite=True)


def _frames_done(path: Path) -> int:
    """frames_done of a cache another process is writing (no lock; a torn read counts as 0)."""
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f.attrs["frames_done"])
    except (OSError, KeyError):
        return 0


def test_kill_9_then_resume_gives_the_uninterrupted_cache(scene_file, reference, tmp_path):
    out = tmp_path / "killed"
    cache = out / "shot.h5"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])}
    command = [sys.executable, "-m", "crowd", "-q", "run", str(scene_file), "-o", str(out)]
    # A random frame past a complete checkpoint: the first one is written right after frame index 3, so a
    # kill as soon as frames_done reads 4 can land inside it (then no checkpoint is complete and the resume
    # rightly starts over; seen once in a fresh-clone suite run, reproduced with a tight poll).
    kill_at = int(np.random.default_rng(int(time.time())).integers(5, FRAME_END))
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while _frames_done(cache) < kill_at and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, f"the run ended before frame {kill_at}: {process.communicate()[1][-2000:]}"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    killed = read_shot_cache(cache)  # readable after kill -9
    assert not killed["complete"] and kill_at <= killed["frames_done"] <= FRAME_END
    _assert_same_frames(reference[0], cache, frames=killed["frames_done"])
    done = subprocess.run(command + ["--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "resumed after frame" in done.stdout
    _assert_same_frames(reference[0], cache)
    assert read_shot_cache(cache)["complete"]


def test_checkpoints_without_warm_starts_resume_cold(scene_file, reference, monkeypatch):
    """A cache written before the damping solves were warm-started has checkpoints without their shares and
    without the contacts predicted to stick; one written between the two (sessions 19-20), without the
    contacts only. Both stay readable and resume, to the uninterrupted run but not to its bits: the first
    resumed substep decides afresh which contacts stick (on the normal-only solve, where the uninterrupted
    run checked held contacts against the friction cone: docs/decisions.md, "sticking predicted"), and
    the contacts that were slipping are held again until they leave the cone once more (docs/decisions.md,
    "friction through the re-solve, slipping contacts"), so a few vertices stick or slip a substep or two
    apart. Measured: 7.0e-6 m either way while the memory was one substep's sticking (session 21), 3.2e-5 m
    (1.2e-4 of the motion) with slipping remembered too; bounded by 3e-4 of the motion (without the shares
    alone the cold solves' imprint was 6.0e-8 m, the points' f32 rounding)."""
    import shutil

    import h5py

    from crowd.scene import read_scene
    from crowd.shot import run_shot
    from crowd.shot_cache import CHECKPOINT_OPTIONAL_ARRAYS

    interrupted = scene_file.parent / "old-checkpoint"
    _run_interrupted_at_index_7(scene_file, interrupted, monkeypatch)
    ref = read_shot_cache(reference[0])
    moved = max(np.abs(c["points"][-1] - c["points"][0]).max() for c in ref["characters"].values())
    for missing in (CHECKPOINT_OPTIONAL_ARRAYS, ("stuck_contacts",)):
        out = scene_file.parent / ("old-checkpoint-" + "-".join(missing))
        shutil.copytree(interrupted, out)
        with h5py.File(out / "shot.h5", "a") as f:
            for group in f["checkpoints"].values():
                for key in missing:
                    del group[key]
        checkpoint = read_checkpoint(out / "shot.h5")
        assert checkpoint["index"] == 6 and not set(missing) & set(checkpoint)
        summary = run_shot(read_scene(scene_file), out, resume=True)
        assert summary["resumed_after_frame"] == 7
        resumed = read_shot_cache(out / "shot.h5")
        assert resumed["complete"] and resumed["frames_done"] == FRAME_END
        _assert_same_frames(reference[0], out / "shot.h5", frames=7)
        differences = [np.abs(resumed["characters"][name]["points"][7:] - c["points"][7:]).max()
                       for name, c in ref["characters"].items()]
        assert max(differences) > 0.0, missing  # cold: other bits
        assert max(differences) < 3e-4 * moved, (missing, max(differences))
