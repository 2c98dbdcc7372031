"""Taichi's CPU worker threads, each pinned to a core of its own (Linux), so a parallel loop is split for real.

Taichi's CPU backend runs a parallel loop on a pool of worker threads while the launching thread waits. On
the 2-vCPU machine of docs/performance.md the Linux scheduler often left both workers on one vCPU (the one
that woke them): a parallel loop then took as long as a serial one, in half the launches or more
(a damping-like tet and vertex pass over a 30-character arena: 1.7-7.7 ms against 3.1-3.7 ms serially,
bimodal). With each worker pinned to its own core the same loop took 1.7-2.1 ms, every launch.

:func:`pin_worker_threads` finds the pool's threads by what they do (a parallel kernel is launched, and the
threads whose CPU clocks advanced are the workers) and gives each one core of the process's allowed set. It
pins only where the pool has exactly one thread per allowed core: with fewer threads (MPI ranks sharing a
machine, ``--threads 1``) the scheduler keeps its freedom. Which thread runs which part of a loop changes no
result (no loop of the step depends on the order of its iterations), so pinning only changes speed.
"""

from __future__ import annotations

import os
import threading
import time

#: Launches of the spin kernel at most, while looking for the workers (each about 2 ms of work).
FIND_LAUNCHES = 20

#: Searches at most, of which two in a row must find the same workers.
FIND_SEARCHES = 6

#: How long a thread busy on its own is watched for [s].
QUIET_SECONDS = 0.005

#: CPU time a thread must gain during the search to count as a worker [ns].
WORKER_MIN_NS = 200_000


def _thread_ids() -> list[int]:
    return [int(t) for t in os.listdir("/proc/self/task")]


def _cpu_ns(tid: int) -> int | None:
    """CPU time of thread ``tid`` of this process [ns], or None where it has exited. The clock id is Linux's
    per-thread CPU-time clock (the encoding glibc's ``pthread_getcpuclockid`` returns)."""
    try:
        return time.clock_gettime_ns((~tid << 3) | 6)
    except OSError:
        return None


def supported() -> bool:
    """Whether this platform can pin threads by id (Linux: per-thread affinity and CPU clocks)."""
    return hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")


def _busy_threads(spin, work, pool_size: int) -> set[int]:
    """Threads other than the calling one that each gained :data:`WORKER_MIN_NS` of CPU time while the spin
    kernel ran (launched until ``pool_size`` of them did, at most :data:`FIND_LAUNCHES` times); with
    ``spin`` None, those that did so in :data:`QUIET_SECONDS` with no kernel running."""
    me = threading.get_native_id()
    start = {t: _cpu_ns(t) for t in _thread_ids() if t != me}
    busy: set[int] = set()
    for _ in range(FIND_LAUNCHES if spin is not None else 1):
        if spin is None:
            time.sleep(QUIET_SECONDS)
        else:
            spin(work, 30_000)
        busy = set()
        for t, before in start.items():
            now = _cpu_ns(t)
            if before is not None and now is not None and now - before >= WORKER_MIN_NS:
                busy.add(t)
        if len(busy) >= pool_size:
            break
    return busy


def find_worker_threads(pool_size: int) -> list[int] | None:
    """Thread ids of Taichi's ``pool_size`` CPU workers, or None where they could not be told apart.

    The threads busy while a parallel spin kernel runs (:func:`_busy_threads`), the same ``pool_size`` of them
    in two searches in a row (up to :data:`FIND_SEARCHES`), less those busy while no kernel runs: right after
    ``ti.init`` a thread of Taichi's own works for some 20-30 ms and exits (measured), and is not a worker.
    Taichi must be initialised on the CPU.
    """
    import numpy as np
    import taichi as ti

    from .handoff_kernels import spin

    work = ti.ndarray(ti.f32, 64 * pool_size)
    work.from_numpy(np.ones(64 * pool_size, np.float32))
    spin(work, 1)  # compile (the compile threads' time is not counted)
    last: set[int] = set()
    for _ in range(FIND_SEARCHES):
        busy = _busy_threads(spin, work, pool_size) - _busy_threads(None, None, pool_size)
        if len(busy) == pool_size and busy == last:
            return sorted(busy)
        last = busy
    return None  # no stable set of workers: leave them to the scheduler


def pin_worker_threads(pool_size: int) -> dict[int, int] | None:
    """Pin each of Taichi's ``pool_size`` CPU workers to one core of this process's allowed set; returns
    {thread id: core}, or None where nothing was pinned (not Linux, a pool smaller or larger than the allowed
    cores, fewer than two cores, or the workers not found)."""
    if not supported() or pool_size < 2:
        return None
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) != pool_size:
        return None
    workers = find_worker_threads(pool_size)
    if workers is None:
        return None
    pinned = {}
    for tid, core in zip(workers, cores):
        try:
            os.sched_setaffinity(tid, {core})
        except OSError:  # the thread exited, or a sandbox forbids it: undo what was done and leave it
            for done in pinned:
                os.sched_setaffinity(done, set(cores))
            return None
        pinned[tid] = core
    return pinned
