"""Ten seconds of a crowd character playing its cycle: without forces it stays in place and does not spin
(issue 7's long-run criterion; standing on the ground is in ``test_long_shot_ground.py``, a file of its own so
that the two long runs go to different test workers)."""

import numpy as np
import pytest

from crowd.rigid import best_rotation
from crowd.scene import parse_scene

from .shot_assets import HEIGHT, write_blob_library

SECONDS = 10
FPS = 24
PERIOD_FRAMES = 12  # the sway loop is 0.5 s


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    folder = tmp_path_factory.mktemp("blob-long")
    write_blob_library(folder / "blob")
    return folder


def _run(library, *, gravity, colliders=()):
    from crowd.shot import Shot

    data = {"shot": {"name": "long", "frame_end": 1 + SECONDS * FPS, "fps": FPS},
            "solver": {"gravity": list(gravity), "cache": str(library / "cache")},
            "defaults": {"asset": str(library / "blob"), "edge_length": 0.14},
            "character": [{"name": "a", "cycle": "sway"}], "collider": list(colliders)}
    shot = Shot(parse_scene(data, path=library / "scene.toml"))
    frames = []
    summary = shot.run(on_frame=lambda index, rows, frame: frames.append((rows[0], frame)))
    return shot, summary, frames


def _turn(instance, index, surface) -> float:
    """Angle [rad] between the simulated surface and the animation placed by the layout at that frame."""
    t = index / FPS
    q, _ = instance.pose(t)
    animated = instance.character.surface_positions(instance.placed_by_layout(q, q)[0]) + \
        instance.surface_detail(t) @ instance.rotation.T
    R = best_rotation(np.ones(len(animated)), surface, animated)
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def test_ten_seconds_without_forces_no_drift_no_spin(library, taichi_f64):
    """Momentum is zero and targeting adds none, so the centroid stays put to round-off over 240 frames,
    and at each full period of the sway (same cycle shape) the orientation is back on the animation: the
    falling-cat wobble inside a period does not accumulate into a spin. Measured (2026-12-13, f64): drift
    1.6e-13 m, largest turn at a full period 0.011 degrees, 6,240 substeps."""
    shot, summary, frames = _run(library, gravity=(0.0, 0.0, 0.0))
    centroids = np.array([row[2] for row, _ in frames])
    assert len(centroids) == SECONDS * FPS + 1
    assert np.abs(centroids - centroids[0]).max() < 1e-9  # [m], over 10 s
    instance = shot.instances[0]
    turns = [_turn(instance, i, frames[i][0][1]) for i in range(0, len(frames), PERIOD_FRAMES)]
    assert max(turns) < np.radians(0.1), np.degrees(turns)
    assert summary["per_character"][0]["max_local_deviation"] < 0.05 * HEIGHT
