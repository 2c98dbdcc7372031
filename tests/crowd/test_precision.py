"""The float32 path: the demo run in single precision (its own process, Taichi's precision is per process)
matches the float64 run of this process to single-precision accuracy."""

import os
import subprocess
import sys

import numpy as np
import pytest

from crowd.cli import main
from crowd.outputs import read_obj


@pytest.mark.slow
def test_float32_demo_matches_float64(tmp_path, taichi_f64):
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    f32 = tmp_path / "f32"
    done = subprocess.run([sys.executable, "-m", "crowd", "-q", "demo", "-o", str(f32), "--frames", "3",
                           "--precision", "f32", "--threads", "2"], cwd=root, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert main(["-q", "demo", "-o", str(tmp_path / "f64"), "--frames", "3"]) == 0
    v32, f_32 = read_obj(f32 / "surface_0003.obj")
    v64, f_64 = read_obj(tmp_path / "f64" / "surface_0003.obj")
    assert np.array_equal(f_32, f_64)
    size = np.ptp(v64, axis=0).max()
    moved = np.abs(v64 - read_obj(tmp_path / "f64" / "surface_0001.obj")[0]).max()
    assert moved > 0.1 * size  # the bodies really moved (fell) between the frames compared
    assert np.abs(v32 - v64).max() < 1e-4 * size
