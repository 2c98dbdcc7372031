"""Faults during a run: Ctrl-C (SIGINT) at a random frame, a full disk, a simulation that blows up, and the
reproducibility that resuming relies on (the same scene and seed give bitwise identical caches on CPU).

``kill -9`` at a random frame and its exact resume are tested in ``tests/crowd/test_resume.py``."""

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from crowd.shot_cache import ShotCacheWriter, read_shot_cache

from .conftest import assert_user_error, cli, scene_text

FRAME_END = 6  # frames 1..6, checkpoints after frames 3 and 5 (every 2 frame indices)


@pytest.fixture(scope="module")
def scene(blob_library, mesh_cache, tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "scene.toml"
    path.write_text(scene_text(blob_library, mesh_cache, frame_end=FRAME_END,
                               character_extra="velocity = [0.5, 0.0, 0.0]"))
    return path


@pytest.fixture(scope="module")
def reference(scene, taichi_f64):
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    out = scene.parent / "reference"
    run_shot(read_scene(scene), out)
    return out / "shot.h5"


def _datasets(path):
    """{name: array} of every dataset of an HDF5 file, and its root attributes."""
    arrays = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: arrays.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset)
                     else None)
        attrs = dict(f.attrs)
    return arrays, attrs


def assert_bitwise_equal(a, b, *, frames: int | None = None):
    """Every dataset equal bit for bit (wall seconds excepted); with frames, only the first frames of the
    per-frame datasets (the rest of an interrupted cache is unwritten)."""
    arrays_a, _ = _datasets(a)
    arrays_b, _ = _datasets(b)
    for name, value in arrays_a.items():
        if name == "frames/seconds" or (frames is not None and name.startswith("checkpoints/")):
            continue
        other = arrays_b[name]
        if frames is not None and name.startswith(("characters/", "frames/")) and value.ndim and \
                len(value) == FRAME_END:
            value, other = value[:frames], other[:frames]
        assert value.dtype == other.dtype and np.array_equal(value, other), f"{name} differs"


def test_the_same_scene_and_seed_give_a_bitwise_identical_cache(scene, reference, taichi_f64):
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    again = scene.parent / "again"
    run_shot(read_scene(scene), again)
    assert_bitwise_equal(reference, again / "shot.h5")
    arrays, attrs = _datasets(reference)
    assert set(arrays) == set(_datasets(again / "shot.h5")[0])  # checkpoints too
    # what a cache records so that a difference can be explained
    import json

    versions = json.loads(attrs["versions"])
    assert {"python", "crowdsim", "taichi", "numpy", "h5py"} <= set(versions)
    assert attrs["precision"] == "f64" and attrs["arch"] == "cpu" and int(attrs["threads"]) == 2
    assert len(attrs["config_hash"]) == 64 and attrs["complete"]


def _frames_done(path: Path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f.attrs["frames_done"])
    except (OSError, KeyError):
        return 0


def test_ctrl_c_at_a_random_frame_stops_cleanly_and_resumes_exactly(scene, reference, tmp_path, capsys,
                                                                    taichi_f64):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])}
    # at frame 2 or 3, so at least three frames remain to be interrupted in. On a loaded machine (the full
    # suite runs MPI shots beside this) the test process can be descheduled long enough for the run to finish
    # between the poll and the signal: it then exits 0 with a complete cache, which tests nothing, so that
    # attempt is made again (at most three).
    for attempt in range(3):
        out = tmp_path / f"interrupted{attempt}"
        cache = out / "shot.h5"
        stop_at = int(np.random.default_rng(int(time.time())).integers(2, FRAME_END - 2))
        # SIGINT back to its default in the child: a suite started in the background (CI, nohup, make test from
        # a script) runs with SIGINT ignored, a child inherits an ignored signal, and Python then never installs
        # its KeyboardInterrupt handler, so the run would simply finish
        process = subprocess.Popen([sys.executable, "-m", "crowd", "-q", "run", str(scene), "-o", str(out)],
                                   env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.monotonic() + 120
        while _frames_done(cache) < stop_at and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert process.poll() is None, f"the run ended before frame {stop_at}: {process.communicate()[1][-2000:]}"
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=60)
        if not (process.returncode == 0 and read_shot_cache(cache)["complete"]):
            break
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    shot = read_shot_cache(cache)  # readable, incomplete, and says so
    assert not shot["complete"] and stop_at <= shot["frames_done"] < FRAME_END
    assert f"holds frames 1..{shot['frames_done']}" in err and f"--resume -o {out}" in err
    assert not (out / "summary.json").exists()
    assert_bitwise_equal(reference, cache, frames=shot["frames_done"])
    status, printed, _ = cli(capsys, "run", scene, "--resume", "-o", out)
    assert status == 0
    if "from the checkpoint after frame" in err:  # what the message promised is what the resume did
        after = err.split("from the checkpoint after frame ")[1].split(")")[0]
        assert f"resumed after frame {after} " in printed, printed
    else:
        assert "from the start (no checkpoint yet)" in err and "resumed" not in printed
    assert read_shot_cache(cache)["complete"]
    assert_bitwise_equal(reference, cache)


def test_a_full_disk_stops_with_one_line_and_a_readable_cache(scene, reference, tmp_path, capsys, monkeypatch,
                                                              taichi_f64):
    original = ShotCacheWriter.write_frame

    def disk_full_at_frame_5(self, index, rows, frame=None):
        if index == 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        original(self, index, rows, frame)

    monkeypatch.setattr(ShotCacheWriter, "write_frame", disk_full_at_frame_5)
    out = tmp_path / "full"
    status, _, err = cli(capsys, "run", scene, "-o", out)
    assert_user_error(status, err, str(out), "no space left", "frame 5", "holds frames 1..4", "--resume")
    monkeypatch.setattr(ShotCacheWriter, "write_frame", original)
    shot = read_shot_cache(out / "shot.h5")
    assert shot["frames_done"] == 4 and not shot["complete"]
    assert_bitwise_equal(reference, out / "shot.h5", frames=4)
    assert not (out / "summary.json").exists() and not list(out.glob(".*"))


def test_a_full_disk_leaves_no_half_written_frame_file(tmp_path, monkeypatch):
    from crowd import outputs

    def fill_the_disk(self, text, *args, **kwargs):
        with open(self, "w") as file:
            file.write(text[: len(text) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", fill_the_disk)
    target = tmp_path / "blob_0003.obj"
    with pytest.raises(OSError):
        outputs.write_obj(target, np.eye(3), np.array([[0, 1, 2]]))
    assert list(tmp_path.iterdir()) == []


def test_a_blow_up_stops_at_its_frame_naming_the_character_and_tets(blob_library, mesh_cache, tmp_path, capsys,
                                                                    taichi_f64):
    path = tmp_path / "scene.toml"  # an absurd drive gain: explicit, it explodes within a few frames
    text = scene_text(blob_library, mesh_cache, frame_end=FRAME_END,
                      character_extra="velocity = [1.0, 0.0, 0.0]\ndrive_stiffness = 3e4")
    path.write_text(text.replace("cfl = 0.9", "cfl = 0.9\nmax_strain_per_step = 100.0"))  # few substeps
    out = tmp_path / "out"
    status, _, err = cli(capsys, "run", path, "-o", out)
    line = assert_user_error(status, err, "simulation blew up", "blob:", "at frame 5", "m/s", "worst tets",
                             "J=", "holds frames 1..4", exit_status=3)
    assert line.count("J=") == 3
    shot = read_shot_cache(out / "shot.h5")
    assert shot["frames_done"] == 4 and not shot["complete"]
    points = shot["characters"]["blob"]["points"]
    assert np.isfinite(points).all() and np.ptp(points[-1], axis=0).max() < 1.0  # the frames before are sane


def test_a_step_the_cfl_cannot_afford_stops_instead_of_hanging(blob_library, mesh_cache, tmp_path, capsys,
                                                               taichi_f64):
    path = tmp_path / "scene.toml"
    path.write_text(scene_text(blob_library, mesh_cache, character_extra="youngs_modulus = 1e10\ndensity = 1.0"))
    status, _, err = cli(capsys, "run", path, "-o", tmp_path / "out")
    assert_user_error(status, err, "blob:", "at frame 2", "substeps for the frame, more than 20000",
                      "holds frames 1..1", exit_status=3)


def test_blow_up_diagnostics_rank_the_worst_tets():
    from crowd.run_checks import worst_tets
    from fem.generators import box_tet_mesh

    mesh = box_tet_mesh((2, 2, 2), (1.0, 1.0, 1.0))
    x = mesh.vertices.copy()
    corner = mesh.tets[3]
    x[corner[0]] = x[corner[1:]].mean(axis=0) * 2 - x[corner[0]]  # fold tet 3 through its opposite face
    x[mesh.tets[7][0]] = np.nan
    worst = worst_tets(mesh, x, count=mesh.tet_count)
    touching = int(np.isin(mesh.tets, mesh.tets[7][0]).any(axis=1).sum())
    assert all(np.isnan(j) for _, j in worst[:touching])  # non-finite first,
    ratios = np.array([j for _, j in worst[touching:]])
    inverted = int((ratios <= 0.0).sum())  # then the inverted ones, most negative first (tet 3 among them),
    assert inverted >= 1 and 3 in [i for i, _ in worst[touching:touching + inverted]]
    assert np.all(np.diff(ratios[:inverted]) >= 0.0) and (ratios[inverted:] > 0.0).all()  # then the rest


def test_missing_usd_extra_for_export_is_named(reference, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)  # as if usd-core were not installed
    target = tmp_path / "shot.usdc"
    status, _, err = cli(capsys, "export", reference, "-o", target)
    assert_user_error(status, err, "pip install 'crowdsim[usd]'")
    assert not target.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("file_name", ["scene.resolved.json", "shot.h5"])
def test_a_full_disk_before_the_first_frame_is_a_user_error(scene, tmp_path, capsys, monkeypatch, file_name,
                                                            taichi_f64):
    """No space for scene.resolved.json or for creating shot.h5: exit 2 with one line naming the folder, the
    files and the fix (nothing was simulated), not exit 1 with an OSError."""
    if file_name == "scene.resolved.json":
        original = Path.write_text

        def no_space(self, *args, **kwargs):
            if self.name == file_name:
                raise OSError(errno.ENOSPC, "No space left on device")
            return original(self, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", no_space)
    else:
        def no_space(*args, **kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(ShotCacheWriter, "__init__", no_space)
    out = tmp_path / "full"
    status, _, err = cli(capsys, "run", scene, "-o", out)
    assert_user_error(status, err, str(out), "no space left on the device while writing scene.resolved.json and "
                      "shot.h5", "before any frame was simulated", "run the same command again")
