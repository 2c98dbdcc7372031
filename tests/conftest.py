"""Shared fixtures. Taichi is initialised once per test process, on the CPU in float64, 2 threads."""

import pytest


@pytest.fixture(scope="session")
def taichi_f64():
    from fem import backend

    return backend.init(arch="cpu", precision="f64", threads=2)
