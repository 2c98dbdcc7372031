"""One shot across MPI ranks (``mpiexec -n 2 crowd run``): the same cache, bit for bit, as one process, with
contacts between characters on different ranks; a killed rank stops the run and the cache resumes exactly."""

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

pytestmark = pytest.mark.mpi

FRAME_END = 10

# Four blobs in a row; the outer two thrown inward, so the pairs (a, b) and (c, d) touch within a few frames,
# and b and c touch when the row compacts. The Hilbert partition on 2 ranks puts {a, b} and {c, d} together,
# so the b-c contacts cross ranks.
SCENE = """
[shot]
name = "mpi"
frame_end = {frame_end}

[solver]
precision = "f64"
threads = 1
cache = "{cache}"
contact_friction = 0.3

[defaults]
asset = "{asset}"
edge_length = 0.12

[[character]]
name = "a"
cycle = "sway"
position = [-1.3, 0.0, 0.0]
velocity = [2.5, 0.0, 0.0]

[[character]]
name = "b"
cycle = "sway"
offset = 0.1
position = [-0.43, 0.0, 0.0]

[[character]]
name = "c"
cycle = "sway"
offset = 0.2
position = [0.43, 0.0, 0.0]

[[character]]
name = "d"
cycle = "sway"
offset = 0.3
position = [1.3, 0.0, 0.0]
velocity = [-2.5, 0.0, 0.0]

[[collider]]
kind = "plane"
friction = 0.5

[output]
checkpoint_every = 3
"""


def _mpiexec():
    path = Path(sys.executable).with_name("mpiexec")
    if not path.exists():
        pytest.skip("mpiexec is not installed (the mpi extra: pip install 'crowdsim[mpi]')")
    return str(path)


def _crowd_mpi(ranks, *args, **kwargs):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "OMPI_", "PMIX_"))}
    return subprocess.Popen([_mpiexec(), "-n", str(ranks), sys.executable, "-m", "crowd", "--quiet", "run", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kwargs)


def write_scene(folder):
    """The blob library and SCENE (frames 1..FRAME_END) in ``folder``; returns the scene file."""
    write_blob_library(folder / "blob")
    path = folder / "scene.toml"
    path.write_text(SCENE.format(frame_end=FRAME_END, cache=folder / "cache", asset=folder / "blob"))
    return path


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("mpi"))


@pytest.fixture(scope="module")
def single(scene_file, taichi_f64):
    """The one-process run (in this process; the scene asks for one thread, so do the ranks)."""
    from crowd.scene import read_scene
    from crowd.shot import run_shot

    out = scene_file.parent / "single"
    summary = run_shot(read_scene(scene_file), out)
    return out / "shot.h5", summary


@pytest.fixture(scope="module")
def two_ranks(scene_file):
    out = scene_file.parent / "two"
    run = _crowd_mpi(2, str(scene_file), "-o", str(out))
    stdout, stderr = run.communicate(timeout=600)
    assert run.returncode == 0, stderr
    return out / "shot.h5"


def _assert_same(a, b, frames=None):
    ref, new = read_shot_cache(a), read_shot_cache(b)
    assert ref["characters"].keys() == new["characters"].keys()
    for name in ref["characters"]:
        for key in ("points", "centroid", "local_deviation"):
            assert np.array_equal(ref["characters"][name][key][:frames], new["characters"][name][key][:frames]), \
                (name, key)
    for key, _ in FRAME_FIELDS:
        if key not in ("seconds", "take"):
            assert np.array_equal(ref["frames"][key][:frames], new["frames"][key][:frames]), key
    return ref, new


def test_two_ranks_give_the_single_process_cache_bit_for_bit(single, two_ranks):
    path, summary = single
    ref, new = _assert_same(path, two_ranks)
    assert new["complete"] and new["frames_done"] == FRAME_END
    assert summary["contacts"] > 0 and ref["frames"]["contacts"].sum() == summary["contacts"]
    # the checkpoints (the whole tet state) are the single process's too, so either can resume the other
    assert ref["checkpoints"] == new["checkpoints"] and ref["checkpoints"]
    for index in ref["checkpoints"]:
        a, b = read_checkpoint(path, before=index + 1), read_checkpoint(two_ranks, before=index + 1)
        assert a.keys() == b.keys() and a["index"] == b["index"] == index
        for key in a:
            assert np.array_equal(a[key], b[key]) if isinstance(a[key], np.ndarray) else a[key] == b[key], \
                (index, key)


def test_contacts_cross_ranks(scene_file, two_ranks):
    """The characters were split across the ranks as the partition says, and some contacts joined characters
    of different ranks (so the cross-rank exchange was exercised)."""
    import json

    summary = json.loads((two_ranks.parent / "summary.json").read_text())
    mpi = summary["mpi"]
    assert mpi["ranks"] == 2
    assert [c["rank"] for c in summary["per_character"]] == [0, 0, 1, 1]
    assert mpi["exchanged_bytes"] > 0 and mpi["cross_rank_substeps"] > 0


def _rank_pid(parent_pid, rank):
    """The pid of the MPI rank ``rank`` started under ``parent_pid`` (by its PMI_RANK)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if b"crowd" in cmdline and f"PMI_RANK={rank}".encode() in environ and \
                f"CROWD_TEST_PARENT={parent_pid}".encode() in environ:
            return int(entry.name)
    return None


def test_killed_rank_stops_the_run_and_the_cache_resumes_exactly(scene_file, single):
    from crowd.surface_cache import open_cache

    out = scene_file.parent / "killed"
    marker = str(os.getpid())
    os.environ["CROWD_TEST_PARENT"] = marker
    try:
        run = _crowd_mpi(2, str(scene_file), "-o", str(out))
    finally:
        del os.environ["CROWD_TEST_PARENT"]
    cache = out / "shot.h5"
    deadline = time.monotonic() + 300
    done = 0
    while time.monotonic() < deadline and run.poll() is None:
        if cache.exists():
            try:
                with open_cache(cache, "crowdsim.shot", "shot cache") as f:
                    done = int(f.attrs["frames_done"])
            except (OSError, ValueError, KeyError):
                pass
        if done >= 5:  # past the first checkpoint (after frame 4)
            break
        time.sleep(0.2)
    pid = _rank_pid(marker, 1)
    assert pid is not None and run.poll() is None, "the run ended before a rank could be killed"
    os.kill(pid, signal.SIGKILL)
    _, stderr = run.communicate(timeout=120)
    assert run.returncode != 0
    killed = read_shot_cache(cache)
    assert not killed["complete"] and 5 <= killed["frames_done"] < FRAME_END
    # resume on two ranks again: the frames after the last checkpoint are simulated again, and the whole cache
    # is the single process's
    resumed = _crowd_mpi(2, str(scene_file), "-o", str(out), "--resume")
    _, stderr = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, stderr
    _, new = _assert_same(single[0], cache)
    assert new["complete"]
