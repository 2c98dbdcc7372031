"""crowd --keep-cores-awake: idle-priority spinners live exactly as long as the command (crowd/awake.py)."""

import os
import subprocess
import sys
import time

import pytest

from crowd.awake import keep_cores_awake


def _alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _cpu_ticks(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def _wait_until(predicate, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def test_spinners_run_at_idle_priority_and_die_with_the_block():
    with keep_cores_awake(2) as pids:
        assert len(pids) == 2
        assert _wait_until(lambda: all(os.sched_getscheduler(p) == os.SCHED_IDLE for p in pids))
        start = [_cpu_ticks(p) for p in pids]
        assert _wait_until(lambda: all(_cpu_ticks(p) > s for p, s in zip(pids, start)), 20.0), "not spinning"
    assert not any(_alive(p) for p in pids)


def test_spinners_die_when_the_block_raises():
    with pytest.raises(RuntimeError, match="boom"):
        with keep_cores_awake(1) as pids:
            raise RuntimeError("boom")
    assert not _alive(pids[0])


def test_spinners_die_with_a_killed_parent():
    """SIGKILL of the running command (no cleanup code runs) still ends its spinners."""
    child = subprocess.Popen([sys.executable, "-c",
                              "import sys, time\nfrom crowd.awake import keep_cores_awake\n"
                              "with keep_cores_awake(1) as pids:\n    print(pids[0], flush=True)\n"
                              "    time.sleep(60)\n"], stdout=subprocess.PIPE, text=True)
    spinner = int(child.stdout.readline())
    assert _wait_until(lambda: _alive(spinner))
    child.kill()
    child.wait()
    assert _wait_until(lambda: not _alive(spinner)), "the spinner outlived its killed parent"


@pytest.mark.parametrize("count", [0, -1, 1.5])
def test_bad_count_is_refused(count):
    with pytest.raises(ValueError, match="count must be a positive integer"):
        with keep_cores_awake(count):
            pass
