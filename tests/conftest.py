"""Shared fixtures. Taichi is initialised on the CPU in float64, 2 threads, afresh for each test module."""

import pytest


@pytest.fixture(scope="module")
def taichi_f64():
    """A fresh Taichi runtime for the module (``fem.backend.reset``): its kernels then get the same offline
    cache keys whatever ran before in this worker, so a second run of the suite compiles almost nothing."""
    from fem import backend

    backend.reset()
    return backend.init(arch="cpu", precision="f64", threads=2)


#: Test files that take minutes (measured with --durations in a fresh-clone `make test`: the ten-second
#: shots 222 s and 102 s, the MPI and resume files 30-70 s). They are collected first, so that with
#: pytest-xdist's ``--dist loadfile`` the workers start on them instead of one worker ending the run alone on
#: one of them while the other idles.
LONG_FILES = ("test_long_shot_ground.py", "test_long_shot.py", "test_mpi.py", "test_mpi_more.py",
              "test_resume.py", "test_skfem_reference.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
