"""Keep idle CPU cores awake while a shot runs (``crowd --keep-cores-awake ...``), for virtual machines.

Every parallel Taichi task on the CPU is handed to worker threads and back through condition variables. On a
virtual machine whose idle vCPUs halt at once (no guest halt-polling, e.g. ``haltpoll.guest_halt_poll_ns=0``
on the kernel command line, as on this project's build machine), each hand-off waits for a halted vCPU to be
woken, tens of microseconds, and a small shot's substep is hundreds of such tasks. Measured on the 2-vCPU
build machine (``bench/crowd_frame.py --keep-cores-awake``, docs/performance.md), seconds per crowd frame
without / with: 1 character 1.9 / 0.60, 10 characters 4.1-4.7 / 3.1-4.0, but 100 characters 18.4-19.3 /
24.5-25.0: a large arena's threads are busy anyway and lose time to the spinners, so use it for small shots
(up to a few tens of thousands of tets).

:func:`keep_cores_awake` starts such processes: ``SCHED_IDLE`` (the scheduler gives them a core only when
nothing else wants it) looping on ``sched_yield``, killed when the context ends or when this process dies
(``PR_SET_PDEATHSIG``). They burn otherwise idle cores (power, other tenants' CPU accounting) and, as measured
above, still cost a busy arena time, which is why it is an opt-in. The same effect without them: enable guest
halt-polling on the VM, where one can.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys

#: The spinner: lowers itself to SCHED_IDLE, asks to be killed when its parent dies (Linux), then spins
#: on sched_yield (a runnable task keeps its vCPU from halting).
_SPINNER = """
import ctypes, os, signal, sys
try:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
except (AttributeError, OSError):
    os.nice(19)
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
except (AttributeError, OSError):
    pass
if os.getppid() != int(sys.argv[1]):
    sys.exit(0)  # the parent is already gone
while True:
    os.sched_yield()
"""


@contextlib.contextmanager
def keep_cores_awake(count: int | None = None):
    """Run ``count`` spinning processes at idle priority for the duration of the block (default: one fewer
    than the cores, at least one); yields their pids. They are killed on exit, on an exception too."""
    if count is None:
        count = max(1, (os.cpu_count() or 1) - 1)
    if int(count) != count or count < 1:
        raise ValueError(f"keep_cores_awake: count must be a positive integer, got {count!r}")
    spinners = [subprocess.Popen([sys.executable, "-c", _SPINNER, str(os.getpid())], stdin=subprocess.DEVNULL,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True) for _ in range(int(count))]
    try:
        yield [p.pid for p in spinners]
    finally:
        for p in spinners:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGKILL)
        for p in spinners:
            p.wait()
