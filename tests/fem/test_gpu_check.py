"""bench/gpu.py, the prepared CUDA check: its comparison runs on the CPU here (``--cpu-only``), and without a
CUDA device it says so instead of passing."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import gpu  # noqa: E402 - bench/gpu.py


def test_compare_is_the_largest_difference_over_the_largest_displacement():
    x0 = np.zeros((5, 3))
    reference = {"x0": x0, "x": x0 + [0.0, -0.02, 0.0]}
    run = {"x": reference["x"] + np.array([[0.0, 0.0, 3e-6]] + [[0.0, 0.0, 1e-6]] * 4)}
    got = gpu.compare(reference, run)
    assert got["diff"] == pytest.approx(3e-6) and got["motion"] == pytest.approx(0.02)
    assert got["ratio"] == pytest.approx(1.5e-4)


def test_the_cpu_svds_agree_within_the_tolerance_the_gpu_is_held_to():
    """The lane SVD and ti.svd runs of the scene differ (round-off), and by less than TOLERANCE: the bound the
    CUDA run must meet is not one the CPU's own two paths already break."""
    done = subprocess.run([sys.executable, "bench/gpu.py", "--cpu-only", "--steps", "40"], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    lanes = [r for r in result["same_results"] if r["run"].endswith("lanes")]
    assert [r["run"] for r in lanes] == ["cpu f32 lanes", "cpu f64 lanes"] and result["pass"]
    for row in lanes:
        precision = row["run"].split()[1]
        assert row["contacts"] > 0 and row["motion"] > 0.01  # the bodies moved and hit the floor
        assert 0.0 < row["ratio"] <= gpu.TOLERANCE[precision] / 10


@pytest.mark.skipif(gpu.cuda_present(), reason="a CUDA device is present")
def test_without_cuda_the_check_refuses_to_pass():
    done = subprocess.run([sys.executable, "bench/gpu.py"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "no CUDA device" in done.stderr
