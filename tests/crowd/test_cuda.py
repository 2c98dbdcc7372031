"""The CUDA path: the demo on a GPU matches the CPU run (skipped where no CUDA device is present)."""

import glob
import os
import subprocess
import sys

import numpy as np
import pytest

from crowd.cli import main
from crowd.outputs import read_obj


def _cuda_present() -> bool:
    try:
        import taichi as ti

        return bool(ti._lib.core.with_cuda()) and bool(glob.glob("/dev/nvidia[0-9]*"))
    except (ImportError, AttributeError):
        return False


@pytest.mark.gpu
@pytest.mark.skipif(not _cuda_present(), reason="no CUDA device on this machine")
def test_cuda_demo_matches_cpu(tmp_path, taichi_f64):
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    done = subprocess.run([sys.executable, "-m", "crowd", "-q", "demo", "-o", str(tmp_path / "gpu"),
                           "--frames", "3", "--arch", "cuda", "--precision", "f64"], cwd=root,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert main(["-q", "demo", "-o", str(tmp_path / "cpu"), "--frames", "3"]) == 0
    gpu, _ = read_obj(tmp_path / "gpu" / "surface_0003.obj")
    cpu, _ = read_obj(tmp_path / "cpu" / "surface_0003.obj")
    # Same f64 arithmetic; only the order of floating-point operations inside kernels may differ.
    assert np.abs(gpu - cpu).max() < 1e-6 * np.ptp(cpu, axis=0).max()
