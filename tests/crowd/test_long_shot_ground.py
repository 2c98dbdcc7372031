"""Ten seconds of a crowd character standing on the ground under gravity while its cycle plays: it neither
creeps nor keeps sinking (issue 7's long-run criterion; the helpers are ``test_long_shot.py``'s)."""

import numpy as np

from .shot_assets import HEIGHT
from .test_long_shot import FPS, PERIOD_FRAMES, _run, library  # noqa: F401 - library is a fixture


def test_ten_seconds_standing_on_the_ground_no_creep_no_sinking(library, taichi_f64):
    """On a frictional ground under gravity the flesh carries the weight: after settling in the first
    second, the character's centroid neither wanders (horizontal excursion bounded, not growing) nor keeps
    sinking (its height over the last five seconds stays within a few millimetres of that over seconds
    1-5). Measured (2026-12-13): sag 1.5 cm then steady (mean height 0.3347 m over seconds 1-5 and over 5-10),
    horizontal rocking 1.9 cm early and 1.5 cm late (2.3 cm at most), kinetic energy peaks 1.16 J early and
    0.92 J late."""
    _, summary, frames = _run(library, gravity=(0.0, -9.81, 0.0), colliders=[{"kind": "plane", "friction": 0.8}])
    centroids = np.array([row[2] for row, _ in frames])
    horizontal = np.linalg.norm(centroids[:, [0, 2]] - centroids[0, [0, 2]], axis=1)
    height = centroids[:, 1]
    second = FPS
    early, late = slice(second, 5 * second), slice(5 * second, None)
    # no creeping: the rocking excursion is bounded and the late part wanders no farther than the early one
    assert horizontal.max() < 0.06 * HEIGHT
    assert horizontal[late].max() < horizontal[early].max() + 0.005
    # no sinking: mean heights over the two halves agree, and the last period is not lower than the rest
    assert abs(height[late].mean() - height[early].mean()) < 0.003
    assert height[-PERIOD_FRAMES:].mean() > height[late].min() - 0.001
    assert height.min() > height[0] - 0.04 * HEIGHT
    energy = np.array([frame["kinetic_energy"] for _, frame in frames])
    assert energy[late].max() < 2.0 * energy[early].max()  # nothing is being pumped up
    assert summary["per_character"][0]["max_local_deviation"] < 0.1 * HEIGHT
