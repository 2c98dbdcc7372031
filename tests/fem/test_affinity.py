"""Taichi's CPU workers pinned one per core (:mod:`fem.affinity`, ``backend.init(pin_threads=...)``).

Each case runs in a fresh process, since the pinning happens at ``ti.init``. The threads found must be the ones
that do a parallel kernel's work (measured from the per-thread CPU clocks, independently of the search), each
on a core of its own; nothing is pinned where it is turned off or the pool does not match the allowed cores;
and a pinned run steps bitwise the same as an unpinned one.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CORES = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []

pytestmark = pytest.mark.skipif(len(CORES) < 2 or not os.path.isdir("/proc/self/task"),
                                reason="needs Linux and at least two allowed cores")

SCRIPT = textwrap.dedent('''
    import json, os, sys, threading, time
    import numpy as np
    from fem import backend
    threads = int(sys.argv[1])
    backend.init(arch="cpu", precision="f32", threads=threads)
    import taichi as ti
    pinned = backend.pinned_workers()
    me = threading.get_native_id()

    def cpu(tid):
        try:
            return time.clock_gettime_ns((~tid << 3) | 6)
        except OSError:
            return None

    from fem.handoff_kernels import spin

    work = ti.ndarray(ti.f32, 256)
    spin(work, 1)
    tids = [int(t) for t in os.listdir("/proc/self/task") if int(t) != me]
    before = {t: cpu(t) for t in tids}
    for _ in range(3):
        spin(work, 200_000)
    gained = {t: cpu(t) - before[t] for t in tids if cpu(t) is not None and before[t] is not None}

    x = ""
    if sys.argv[2] == "step":
        from fem.generators import box_tet_mesh
        from fem.materials import StableNeoHookean
        from fem.model import ModelBuilder
        from fem.solver import Solver
        builder = ModelBuilder()
        builder.add_body(box_tet_mesh((8, 4, 4), (0.4, 0.2, 0.2)), StableNeoHookean(youngs_modulus=2e4,
                         poisson_ratio=0.4, density=1000.0), name="box", damping=0.02)
        model = builder.finalize(loops="parallel")
        solver, state, control = Solver(model), model.state(), model.control()
        rng = np.random.default_rng(1)
        state.set(velocities=rng.standard_normal((model.vertex_count, 3)))
        for _ in range(5):
            solver.step(state, state, control, 1e-3)
        x = state.positions().tobytes().hex()
    print(json.dumps({"pinned": {str(t): c for t, c in pinned.items()},
                      "affinity": {str(t): sorted(os.sched_getaffinity(t)) for t in pinned},
                      "gained": {str(t): g for t, g in gained.items()}, "x": x}))
''')


def _run(threads: int, step: bool = False, **env) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(threads), "step" if step else "-"], cwd=ROOT,
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT), **env},
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_workers_pinned_one_per_core_and_they_do_the_work():
    run = _run(len(CORES))
    pinned = {int(t): c for t, c in run["pinned"].items()}
    assert sorted(pinned.values()) == CORES  # each allowed core once
    for t, core in pinned.items():
        assert run["affinity"][str(t)] == [core]
    gained = {int(t): ns for t, ns in run["gained"].items()}
    total = sum(gained.values())
    assert total > 0
    # The parallel kernel's time went to the pinned threads. (How it split between them depends on the load:
    # in the suite another process can hold one of the cores, and the other worker then takes the larger share.)
    assert sum(gained[t] for t in pinned) >= 0.95 * total


def test_nothing_pinned_when_turned_off_or_the_pool_does_not_match_the_cores():
    assert _run(len(CORES), CROWDSIM_PIN_THREADS="0")["pinned"] == {}
    assert _run(1)["pinned"] == {}
    assert _run(len(CORES) + 1)["pinned"] == {}


def test_pinned_and_unpinned_runs_step_the_same_bits():
    pinned = _run(len(CORES), step=True)
    free = _run(len(CORES), step=True, CROWDSIM_PIN_THREADS="0")
    assert pinned["pinned"] and not free["pinned"]
    assert pinned["x"] and pinned["x"] == free["x"]
