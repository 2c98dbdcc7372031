"""Shared pieces of the reliability suite: a tiny cycle library, scene files, and the CLI called in-process."""

from pathlib import Path

import pytest

from crowd.cli import main

from ..crowd.shot_assets import write_blob_library

#: A tiny, fast scene (a 240-tet blob, soft so the CFL limit allows few substeps): the faults tests run it
#: several times. {asset}, {cache}, {extra_defaults}, {characters} are filled in per test.
SCENE = """
[shot]
name = "reliability"
frame_end = {frame_end}

[solver]
cfl = 0.9
cache = "{cache}"

[defaults]
asset = "{asset}"
edge_length = 0.18
youngs_modulus = 1e4
target_stiffness = 100.0
{extra_defaults}

[[character]]
name = "blob"
cycle = "sway"
{character_extra}

[[collider]]
kind = "plane"

[output]
checkpoint_every = 2
"""


@pytest.fixture(autouse=True)
def _taichi_first(taichi_f64):
    """Taichi initialised by the suite's fixture (CPU, f64, 2 threads) before any command would initialise
    it with other settings (``crowd secondary`` and ``crowd run`` call ``backend.init``)."""


@pytest.fixture(scope="session")
def blob_library(tmp_path_factory) -> Path:
    """A folder with the blob library (rest.obj, sway.npz)."""
    folder = tmp_path_factory.mktemp("library") / "blob"
    write_blob_library(folder)
    return folder


@pytest.fixture(scope="session")
def mesh_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


def scene_text(blob_library, mesh_cache, *, frame_end: int = 4, extra_defaults: str = "",
               character_extra: str = "") -> str:
    return SCENE.format(frame_end=frame_end, asset=blob_library, cache=mesh_cache, extra_defaults=extra_defaults,
                        character_extra=character_extra)


def cli(capsys, *argv) -> tuple[int, str, str]:
    """crowd.cli.main in-process: (exit status, stdout, stderr without INFO log lines)."""
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    err = "\n".join(line for line in captured.err.splitlines() if not line.startswith("INFO "))
    return status, captured.out, err


def assert_user_error(status, err, *fragments, exit_status: int = 2):
    """A user error: the exit status, one line (no traceback) holding every fragment."""
    assert status == exit_status, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if not line.startswith("WARNING ")]
    assert len(lines) == 1, err
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"
    return lines[0]
