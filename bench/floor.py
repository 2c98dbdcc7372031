"""This machine's ceilings, measured in the run that quotes them: memory copy bandwidth and vector FMA peak.

The floor of an FEM substep (issue 10) is the larger of (bytes it must move / copy bandwidth) and (its flops
/ the vector FMA peak); a benchmark that reports a ratio to the floor measures the floor in the same run,
since the machine is shared and its clock moves with load. Each ceiling runs in its own process (the FMA
peak needs ``real_matrix_scalarize=False``, a process-wide Taichi setting):

- ``copy``: numpy ``copyto`` of 256 MiB float32 arrays split over the threads (memcpy, streaming stores);
  bytes counted read + write;
- ``taichi copy``: a Taichi kernel copying one 256 MiB ``ti.field`` to another (what our kernels reach);
- ``fma``: a Taichi kernel of 16 coupled 16-wide f32 ``ti.Vector`` multiply-add chains per loop item (a
  nonlinear recurrence fast math cannot fold), 2 flops per lane per multiply-add (perf-baselines.md: 41-49 %
  of the AVX-512 peak, what Taichi code gets).

Medians of ``--repeat`` timed runs after a warm-up.

    python bench/floor.py [--threads 2] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # fem.backend.cpu_flags, from a checkout without the install too
COPY_BYTES = 256 * 2**20


def _median_seconds(run, repeat: int) -> float:
    run()
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        run()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def numpy_copy(threads: int, repeat: int) -> float:
    """Copy bandwidth [GB/s] of numpy copyto, the arrays split into one slice per Python thread."""
    import numpy as np

    n = COPY_BYTES // 4
    source, target = np.ones(n, np.float32), np.zeros(n, np.float32)
    bounds = np.linspace(0, n, threads + 1).astype(int)

    def run():
        workers = [threading.Thread(target=np.copyto, args=(target[a:b], source[a:b]))
                   for a, b in zip(bounds[:-1], bounds[1:])]
        for w in workers:
            w.start()
        for w in workers:
            w.join()

    return 2 * COPY_BYTES / _median_seconds(run, repeat) / 1e9


def taichi_copy(threads: int, repeat: int) -> float:
    """Copy bandwidth [GB/s] of a Taichi kernel between two f32 fields."""
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, offline_cache=False, log_level=ti.WARN)
    n = COPY_BYTES // 4
    a, b = ti.field(ti.f32, n), ti.field(ti.f32, n)
    a.fill(1.0)

    @ti.kernel
    def copy():
        for i in a:
            b[i] = a[i]

    def run():
        copy()
        ti.sync()

    return 2 * COPY_BYTES / _median_seconds(run, repeat) / 1e9


def vector_isa() -> str:
    """The widest x86 vector extension this CPU reports ("avx512f", "avx2", "avx", "sse" or "unknown")."""
    from fem.backend import cpu_flags

    return next((isa for isa in ("avx512f", "avx2", "avx", "sse") if isa in cpu_flags()), "unknown")


def taichi_fma(threads: int, repeat: int) -> float:
    """Vector multiply-add rate [GFLOP/s] of 16-wide f32 ti.Vector chains (real_matrix_scalarize=False).

    Each loop item runs 8 pairs of coupled chains, x <- x y + b then y <- y x + b: a nonlinear recurrence, so
    no reassociation can shorten it. (Linear chains x <- a x + b, which this probe used until session 13, are
    folded by fast math: two steps become one multiply-add by a^2, and an AVX2 machine of 2 cores at 2.45 GHz,
    157 GFLOP/s at its hardware peak, read 666-702.) The pair (0.5, 0.5) is a fixed point for b = 0.25 and
    the values stay near it."""
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, real_matrix_scalarize=False, offline_cache=False,
            log_level=ti.WARN)
    items, rounds, pairs, lanes = 4096, 1024, 8, 16
    out = ti.field(ti.f32, items)

    @ti.kernel
    def fma():
        for i in range(items):
            b = ti.Vector([0.25] * lanes, ti.f32)
            x0 = ti.Vector([0.5 + i * 1e-9] * lanes, ti.f32)
            x1, x2, x3, x4, x5, x6, x7 = (x0 + 1e-3, x0 + 2e-3, x0 + 3e-3, x0 + 4e-3, x0 + 5e-3, x0 + 6e-3,
                                          x0 + 7e-3)
            y0, y1, y2, y3, y4, y5, y6, y7 = (x0 - 1e-3, x0 - 2e-3, x0 - 3e-3, x0 - 4e-3, x0 - 5e-3, x0 - 6e-3,
                                              x0 - 7e-3, x0 - 8e-3)
            for _ in range(rounds):
                x0 = x0 * y0 + b
                x1 = x1 * y1 + b
                x2 = x2 * y2 + b
                x3 = x3 * y3 + b
                x4 = x4 * y4 + b
                x5 = x5 * y5 + b
                x6 = x6 * y6 + b
                x7 = x7 * y7 + b
                y0 = y0 * x0 + b
                y1 = y1 * x1 + b
                y2 = y2 * x2 + b
                y3 = y3 * x3 + b
                y4 = y4 * x4 + b
                y5 = y5 * x5 + b
                y6 = y6 * x6 + b
                y7 = y7 * x7 + b
            s = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + y0 + y1 + y2 + y3 + y4 + y5 + y6 + y7
            out[i] = s.sum()

    def run():
        fma()
        ti.sync()

    seconds = _median_seconds(run, repeat)
    total = out.to_numpy().astype("float64").sum()
    expected = items * 2 * pairs * lanes * 0.5
    if abs(total - expected) > 1e-2 * expected:  # the chains left their fixed point: the count would be wrong
        raise RuntimeError(f"bench/floor.py fma: the chains drifted (sum {total}, expected about {expected})")
    return 2 * items * rounds * 2 * pairs * lanes / seconds / 1e9


MEASURES = {"copy": numpy_copy, "taichi_copy": taichi_copy, "fma": taichi_fma}


def measure(threads: int = 2, repeat: int = 5) -> dict:
    """{"copy": GB/s, "taichi_copy": GB/s, "fma": GFLOP/s}, each measured in a fresh process now."""
    result = {}
    for name in MEASURES:
        out = subprocess.run([sys.executable, __file__, "--one", name, "--threads", str(threads), "--repeat",
                              str(repeat)], cwd=ROOT, capture_output=True, text=True, check=True)
        result[name] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def floor_rate(bytes_per_tet: float, flops_per_tet: float, ceilings: dict) -> float:
    """The floor [tet-substeps/s]: the slower of moving the bytes at the copy bandwidth and doing the flops at
    the vector FMA rate."""
    return min(ceilings["copy"] * 1e9 / bytes_per_tet, ceilings["fma"] * 1e9 / flops_per_tet)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--one", choices=sorted(MEASURES), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(MEASURES[args.one](args.threads, args.repeat)))
        return
    c = measure(args.threads, args.repeat)
    print(f"ceilings measured now, {args.threads} threads, median of {args.repeat}")
    print("| ceiling | value |")
    print("|---|---|")
    print(f"| copy bandwidth, numpy copyto 256 MiB | {c['copy']:.1f} GB/s |")
    print(f"| copy bandwidth, Taichi field kernel 256 MiB | {c['taichi_copy']:.1f} GB/s |")
    print(f"| f32 multiply-add, Taichi 16-wide vectors ({vector_isa()}) | {c['fma']:.1f} GFLOP/s |")


if __name__ == "__main__":
    main()
