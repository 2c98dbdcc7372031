"""Whether an arena's damping solves run faster with every loop serial, one launch per solve, than with
parallel loops and a launch per CG iteration: measured on the arena's own connectivity when its Model is
built (``Model(loops="auto")``).

The per-loop model of :func:`fem.backend.serial_loop` (a parallel loop costs the hand-off plus W / p) picks
parallel tet loops from a few thousand tets, and a solve then takes a launch per iteration. Measured on the
2-vCPU build machine with the workers pinned (docs/performance.md, session 10), one body of 15,165 tets ran
a crowd frame 25 % faster with every loop serial, ten bodies of 20,524 tets 8 % faster, and 16 bodies of
31,982 tets 7 % slower: the hand-offs inside an iteration, its launch and the speed-up the second core gives
depend on the machine and on the arena, so this module times them. :func:`solve_serially` runs
:mod:`fem.solve_probe_kernels`' iteration both ways, interleaved, and compares medians; it costs some 80-250
ms per Model (more for bigger arenas), and only arenas up to :data:`PROBE_MAX_TETS` are probed. Serial and
parallel loops give the same bits, so the outcome changes only speed.
"""

from __future__ import annotations

import time

import numpy as np

#: Arenas above this many tets keep parallel loops unprobed (measured: 59,887 tets already ran 27 % faster
#: parallel on two vCPUs, and cores only add to that).
PROBE_MAX_TETS = 200_000

#: Iterations per timed run, and runs of each kind (interleaved; the medians are compared).
PROBE_ITERATIONS = 8
PROBE_RUNS = 5


def solve_serially(tets: np.ndarray, incidence_offsets: np.ndarray, incidence_entries: np.ndarray,
                   masses: np.ndarray) -> tuple[bool, float, float]:
    """(serial is faster, serial seconds, parallel seconds) per iteration of the probe solve over an arena
    with ``tets`` (T, 4) int, its vertex incidence ``incidence_offsets`` (V + 1,) and ``incidence_entries``
    (4 T,) (entry = 4 tet + corner) and ``masses`` (V,) [kg]. Taichi must be initialised on the CPU."""
    import taichi as ti

    from . import backend
    from .solve_probe_kernels import iteration_parallel, solve_serial

    T, V = len(tets), len(masses)
    rng = np.random.default_rng(0)
    real = backend.real
    dtype = np.float64 if real == ti.f64 else np.float32

    def vectors(values, n):
        field = ti.Vector.ndarray(n, real, len(values))
        field.from_numpy(values.astype(dtype))
        return field

    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    arrays = []
    tet_array = ti.Vector.ndarray(4, ti.i32, T)
    tet_array.from_numpy(np.ascontiguousarray(tets, dtype=np.int32))
    arrays.append(tet_array)
    for matrices in (eye, eye + 0.01 * rng.standard_normal((T, 3, 3))):
        field = ti.Matrix.ndarray(3, 3, real, T)
        field.from_numpy(np.ascontiguousarray(matrices, dtype=dtype))
        arrays.append(field)
    arrays.append(ti.Vector.ndarray(3, real, (T, 4)))
    for values in (incidence_offsets, incidence_entries):
        field = ti.ndarray(ti.i32, len(values))
        field.from_numpy(np.ascontiguousarray(values, dtype=np.int32))
        arrays.append(field)
    mass = ti.ndarray(real, V)
    mass.from_numpy(np.ascontiguousarray(masses, dtype=dtype))
    arrays.append(mass)
    for _ in range(3):
        arrays.append(vectors(rng.standard_normal((V, 3)), 3))
    terms = ti.ndarray(real, V)
    sums = ti.ndarray(real, 64 if V >= 64 else V)
    arrays += [terms, sums]

    def parallel_run():
        for _ in range(PROBE_ITERATIONS):
            iteration_parallel(*arrays)

    def serial_run():
        solve_serial(*arrays, PROBE_ITERATIONS)

    times = {parallel_run: [], serial_run: []}
    for run in times:
        run()  # compile, and warm the caches
    for _ in range(PROBE_RUNS):
        for run, taken in times.items():
            started = time.perf_counter()
            run()
            taken.append(time.perf_counter() - started)
    serial = float(np.median(times[serial_run])) / PROBE_ITERATIONS
    parallel = float(np.median(times[parallel_run])) / PROBE_ITERATIONS
    return serial <= parallel, serial, parallel
