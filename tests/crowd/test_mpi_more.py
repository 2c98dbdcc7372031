"""More of one shot across MPI ranks, in its own file so that pytest-xdist runs it beside test_mpi.py: a rank
that fails stops every rank with a clear message, and the built-in demo shot on 2 ranks is the one-process
shot bit for bit."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from crowd.shot_cache import read_shot_cache

from .test_mpi import _assert_same, _crowd_mpi, _mpiexec, write_scene

pytestmark = pytest.mark.mpi


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("mpi_more"))


def test_a_failing_rank_stops_every_rank_and_names_the_character(scene_file):
    """An exception in rank 1 alone (injected by the test when it is about to emit frame index 3): rank 1
    says what failed and aborts every rank; the cache keeps the frames before, readable. Then a shot that
    needs too many substeps (E = 1e10, density 1 on d): every rank stops at the same frame, rank 1 (d's) names
    it, rank 0 closes the cache, and the exit status is a blow-up's."""
    out = scene_file.parent / "failing"
    inject = ("import os, sys\n"
              "from crowd import cli, shot\n"
              "if os.environ.get('PMI_RANK') == '1':\n"
              "    emit = shot.Shot._emit\n"
              "    def failing(self, on_frame, index, *args):\n"
              "        if index == 3:\n"
              "            raise RuntimeError('injected fault')\n"
              "        return emit(self, on_frame, index, *args)\n"
              "    shot.Shot._emit = failing\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
    run = subprocess.run([_mpiexec(), "-n", "2", sys.executable, "-c", inject, "--quiet", "run", str(scene_file),
                          "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode != 0
    assert "rank 1 of 2 failed: RuntimeError: injected fault" in run.stderr, run.stderr
    assert "stopping every rank" in run.stderr and "--resume" in run.stderr
    cache = read_shot_cache(out / "shot.h5")
    assert cache["frames_done"] == 3 and not cache["complete"]

    path = scene_file.parent / "stiff.toml"
    path.write_text(scene_file.read_text() + '\n[[override]]\ncharacters = ["d"]\nyoungs_modulus = 1e10\n'
                    'density = 1.0\n')
    out = scene_file.parent / "stiff"
    run = _crowd_mpi(2, str(path), "-o", str(out))
    _, stderr = run.communicate(timeout=300)
    assert run.returncode == 3, stderr  # a blow-up (docs/reliability.md)
    assert "rank 0: stopped at frame 2 with the other ranks (rank 1 names the character)" in stderr, stderr
    assert "d: the simulation blew up at frame 2" in stderr and "substeps" in stderr, stderr
    assert read_shot_cache(out / "shot.h5")["frames_done"] == 1


def test_the_demo_shot_on_two_ranks_is_the_single_process_shot(tmp_path):
    """The built-in crowd shot's first frames (f32, one thread per process) on 1 and on 2 ranks: the same
    surfaces, per-frame numbers and checkpointable state, bit for bit (its contacts start later in the shot:
    the blob scene above has contacts across ranks from the start)."""
    scene = Path(__file__).parents[2] / "examples" / "tilt_crowd.toml"
    options = ["--frame-end", "3", "--threads", "1"]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "OMPI_", "PMIX_"))}
    single = subprocess.run([sys.executable, "-m", "crowd", "--quiet", "run", str(scene), "-o", str(tmp_path / "one"),
                             *options], capture_output=True, text=True, env=env, timeout=600)
    assert single.returncode == 0, single.stderr
    two = _crowd_mpi(2, str(scene), "-o", str(tmp_path / "two"), *options)
    _, stderr = two.communicate(timeout=600)
    assert two.returncode == 0, stderr
    ref, new = _assert_same(tmp_path / "one" / "shot.h5", tmp_path / "two" / "shot.h5")
    assert len(ref["characters"]) == 16 and new["frames_done"] == 3
    import json

    mpi = json.loads((tmp_path / "two" / "summary.json").read_text())["mpi"]
    assert sum(mpi["characters_per_rank"]) == 16 and min(mpi["characters_per_rank"]) > 0
