"""Stationary cycles: rigid-path round trips, yaw recovery, and loop closure.

Tolerances. Frames are float32, so a position of magnitude L carries a round-off of up to eps32 * L / 2
(eps32 = 1.19e-7). A recovered position goes through a handful of float32-rounded inputs and one float32
rounding of the output, so it is held to 8 * eps32 * L, L = the largest coordinate magnitude in the test (the
character plus how far its path takes it); yaw to the same bound divided by the character's radius.
"""

import numpy as np
import pytest

from cycles import Cycle, apply_locomotion, close_loop, extract_yaw, make_stationary, seam_residual
from cycles.stationary import yaw_rotations

from .shapes import breathing_frames, deformed_box, icosphere, rotation_y

EPS32 = float(np.finfo(np.float32).eps)


def stationary_box(*, frame_count=24) -> Cycle:
    vertices, faces = deformed_box()
    return Cycle(vertices, faces, breathing_frames(vertices, faces, frame_count=frame_count), fps=24, name="sway")


def rigid_path(frame_count: int) -> tuple[np.ndarray, np.ndarray]:
    """A ground-plane path (translation [m] (frame_count, 3), y = 0) and a yaw [rad] (frame_count,) turning
    through more than a full circle, both starting at zero."""
    k = np.arange(frame_count) / (frame_count - 1)
    translation = np.stack([2.5 * k + 0.3 * np.sin(5.0 * k), np.zeros_like(k), -1.5 * k ** 2], axis=1)
    yaw = 7.5 * k + 0.4 * np.sin(9.0 * k)
    return translation, yaw


def test_yaw_rotation_convention():
    # Positive yaw turns +z toward +x; the matrices are proper rotations and match the test's own.
    np.testing.assert_allclose(yaw_rotations(np.array([np.pi / 2]))[0] @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    for angle in (-2.0, 0.3, 3.1):
        np.testing.assert_allclose(yaw_rotations(np.array([angle]))[0], rotation_y(angle), atol=1e-15)


def test_rigid_path_round_trip():
    stationary = stationary_box()
    translation, yaw = rigid_path(stationary.frame_count)
    weights = np.zeros(stationary.vertex_count)
    triangles = stationary.rest_vertices[stationary.faces]
    areas = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]),
                                 axis=1)
    np.add.at(weights, stationary.faces.ravel(), np.repeat(areas / 3.0, 3))
    pivot = weights @ stationary.frames[0].astype(np.float64) / weights.sum() * np.array([1.0, 0.0, 1.0])
    moved = np.stack([(frame.astype(np.float64) - pivot) @ rotation_y(angle).T + pivot + shift
                      for frame, angle, shift in zip(stationary.frames, yaw, translation)])
    walking = stationary.replace(frames=moved.astype(np.float32))

    result = make_stationary(walking)

    size = np.abs(moved).max()
    tolerance = 8.0 * EPS32 * size
    assert np.abs(moved - stationary.frames).max() > 1.0  # the path really moves the character
    np.testing.assert_allclose(result.frames, stationary.frames, rtol=0, atol=tolerance)
    np.testing.assert_allclose(result.root_translation, pivot + translation, rtol=0, atol=tolerance)
    radius = np.linalg.norm(stationary.rest_vertices[:, [0, 2]] - pivot[[0, 2]], axis=1).max()
    np.testing.assert_allclose(result.root_yaw, yaw, rtol=0, atol=tolerance / radius)
    assert result.root_yaw[-1] > 2.0 * np.pi  # unwrapped, continuous
    back = apply_locomotion(result.frames, result.root_translation, result.root_yaw)
    np.testing.assert_allclose(back, moved, rtol=0, atol=tolerance)


def test_already_stationary_cycle_is_unchanged():
    stationary = stationary_box()
    result = make_stationary(stationary)
    size = np.abs(stationary.frames).max()
    np.testing.assert_allclose(result.frames, stationary.frames, rtol=0, atol=2.0 * EPS32 * size)
    np.testing.assert_allclose(result.root_yaw, 0.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(result.root_translation, np.broadcast_to(result.root_translation[0], (24, 3)),
                               rtol=0, atol=2.0 * EPS32 * size)
    np.testing.assert_array_equal(result.rest_vertices, stationary.rest_vertices)
    assert (result.fps, result.loop, result.name) == (stationary.fps, stationary.loop, stationary.name)


def test_make_stationary_twice_keeps_the_channel():
    stationary = stationary_box()
    translation, yaw = rigid_path(stationary.frame_count)
    moved = apply_locomotion(stationary.frames, translation + [0.1, 0.0, 0.2], yaw)
    once = make_stationary(stationary.replace(frames=moved.astype(np.float32)))
    twice = make_stationary(once)
    tolerance = 8.0 * EPS32 * np.abs(moved).max()
    np.testing.assert_allclose(twice.frames, once.frames, rtol=0, atol=tolerance)
    np.testing.assert_allclose(twice.root_translation, once.root_translation, rtol=0, atol=tolerance)
    np.testing.assert_allclose(twice.root_yaw, once.root_yaw, rtol=0, atol=1e-5)
    # A cycle that carries a channel and still has root motion in its frames gets it composed in.
    extra = apply_locomotion(once.frames, np.array([[0.0, 0.0, 0.0]] + [[0.5, 0.0, -0.25]] * 23), [0.0] + [0.7] * 23)
    composed = make_stationary(once.replace(frames=extra.astype(np.float32)))
    world = apply_locomotion(composed.frames, composed.root_translation, composed.root_yaw)
    expected_world = apply_locomotion(extra, once.root_translation, once.root_yaw)
    np.testing.assert_allclose(world, expected_world, rtol=0, atol=tolerance)


@pytest.mark.parametrize("angle", [0.0, 0.4, -1.3, 2.9, -3.1, np.pi])
def test_yaw_recovery_of_known_rotations(angle):
    vertices, _ = deformed_box()
    weights = np.random.default_rng(3).uniform(0.5, 1.5, len(vertices))
    centroid = weights @ vertices / weights.sum()
    turned = (vertices - centroid) @ rotation_y(angle).T + centroid + np.array([3.0, 0.2, -7.0])
    yaw = extract_yaw(np.stack([vertices, turned]), weights)
    assert yaw[0] == 0.0
    # Up to the 2 pi ambiguity of a single step (np.unwrap cannot know an angle of exactly pi's sign).
    assert np.angle(np.exp(1j * (yaw[1] - angle))) == pytest.approx(0.0, abs=1e-12)


def test_yaw_is_the_least_squares_optimum_even_for_a_mirrored_pose():
    """Against brute force: for non-rigid frames (noise, and a mirror image, which no rotation matches) the
    extracted yaw minimises the weighted ground-plane misfit over all rotations."""
    vertices, _ = deformed_box()
    rng = np.random.default_rng(11)
    weights = rng.uniform(0.2, 2.0, len(vertices))
    noisy = (vertices @ rotation_y(1.1).T) + 0.05 * rng.standard_normal(vertices.shape)
    mirrored = vertices * np.array([-1.0, 1.0, 1.0])
    frames = np.stack([vertices, noisy, mirrored])
    yaw = extract_yaw(frames, weights)

    def centred(points):
        return (points - weights @ points / weights.sum())[:, [0, 2]]

    def misfit(frame, angles):
        """Weighted misfit sum_i w_i |R(angle) q_i - r_i|^2 in the ground plane, shape (angle_count,)."""
        reference, current = centred(vertices), centred(frame)
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        x = c * reference[None, :, 0] + s * reference[None, :, 1] - current[None, :, 0]
        z = -s * reference[None, :, 0] + c * reference[None, :, 1] - current[None, :, 1]
        return (x ** 2 + z ** 2) @ weights

    grid = np.linspace(-np.pi, np.pi, 20001)
    for i_frame in (1, 2):
        assert misfit(frames[i_frame], yaw[i_frame:i_frame + 1])[0] <= misfit(frames[i_frame], grid).min() + 1e-9


def test_yaw_is_unwrapped_over_many_turns():
    vertices, _ = deformed_box()
    angles = np.arange(40) * 0.45 - 2.0
    frames = np.stack([vertices @ rotation_y(angle).T for angle in angles])
    yaw = extract_yaw(frames, np.ones(len(vertices)))
    np.testing.assert_allclose(yaw, angles - angles[0], rtol=0, atol=1e-12)


def test_errors():
    vertices = np.zeros((4, 3))
    vertices[:, 1] = np.arange(4.0)
    with pytest.raises(ValueError, match=r"frames\[0\]: yaw is undefined"):
        extract_yaw(np.stack([vertices, vertices]), np.ones(4))
    cycle = stationary_box()
    with pytest.raises(ValueError, match=r"vertex_weights must have shape \(98,\)"):
        make_stationary(cycle, vertex_weights=np.ones(3))
    with pytest.raises(ValueError, match="vertex_weights must be finite and >= 0 with a positive sum"):
        make_stationary(cycle, vertex_weights=-np.ones(cycle.vertex_count))
    with pytest.raises(ValueError, match="method must be one of distribute, crossfade, got 'blend'"):
        close_loop(cycle, method="blend")
    with pytest.raises(ValueError, match=r"crossfade_frames must be an integer with 3 <= crossfade_frames <= 23"):
        close_loop(cycle, method="crossfade", crossfade_frames=2)
    with pytest.raises(ValueError, match="crossfade_frames must be"):
        close_loop(cycle, method="crossfade")
    with pytest.raises(ValueError, match="crossfade_frames is only used with method='crossfade'"):
        close_loop(cycle, crossfade_frames=5)
    with pytest.raises(ValueError, match="close_loop needs at least 4"):
        close_loop(cycle.replace(frames=cycle.frames[:3]))


# ---------------------------------------------------------------------------------------------- closure

def test_seam_residual_is_frame_zero_minus_the_quadratic_continuation():
    vertices, _ = icosphere(subdivisions=1)
    k = np.arange(9.0)[:, None, None]
    a, b, c = vertices, np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, -0.03])
    frames = a + b * k + c * k ** 2
    continued = a + b * 9 + c * 81  # where the quadratic motion would be at frame N = 9
    np.testing.assert_allclose(seam_residual(frames), frames[0] - continued, rtol=0, atol=1e-12)


def drifting_sway() -> tuple[Cycle, np.ndarray]:
    """A loop that does not come back: a periodic sway plus a steady drift, and the sway alone."""
    vertices, faces = icosphere(subdivisions=2)
    frame_count = 32
    k = np.arange(frame_count)[:, None, None]
    sway = vertices[None] + 0.08 * np.sin(2.0 * np.pi * k / frame_count + vertices[None, :, :1]) * [1.0, 0.3, 0.5]
    drift = k * np.array([0.004, -0.001, 0.002])
    cycle = Cycle(vertices, faces, (sway + drift).astype(np.float32), fps=24, name="sway")
    return cycle, sway


@pytest.mark.parametrize("method, crossfade_frames", [("distribute", None), ("crossfade", 3), ("crossfade", 8)])
def test_closure_brings_the_seam_residual_to_round_off(method, crossfade_frames):
    cycle, _ = drifting_sway()
    before = np.abs(seam_residual(cycle.frames)).max()
    closed = close_loop(cycle.replace(loop=False), method=method, crossfade_frames=crossfade_frames)
    tolerance = 8.0 * EPS32 * np.abs(cycle.frames).max()
    assert before > 100.0 * tolerance
    assert np.abs(seam_residual(closed.frames)).max() <= tolerance
    assert closed.loop
    if method == "crossfade":
        untouched = cycle.frame_count - crossfade_frames
        np.testing.assert_array_equal(closed.frames[:untouched], cycle.frames[:untouched])
        # The last frame carries most of the shift: m / (m + 1) of the residual.
        shift = closed.frames[-1].astype(np.float64) - cycle.frames[-1]
        np.testing.assert_allclose(shift, crossfade_frames / (crossfade_frames + 1) * seam_residual(cycle.frames),
                                   rtol=0, atol=tolerance)
    else:
        np.testing.assert_array_equal(closed.frames[0], cycle.frames[0])


def test_distribute_removes_a_steady_drift():
    """The drift of a sway that does not come back is removed; what is left is the sway plus the small
    seam residual of the sway itself, spread over the cycle (third order in the frame step)."""
    cycle, sway = drifting_sway()
    closed = close_loop(cycle)
    frame_step = 2.0 * np.pi / cycle.frame_count
    allowance = 0.08 * np.sqrt(1.0 + 0.09 + 0.25) * frame_step ** 3 + 8.0 * EPS32 * np.abs(sway).max()
    assert np.abs(cycle.frames - sway).max() > 0.1
    assert np.abs(closed.frames - sway).max() <= allowance


def test_static_pose_with_drift_closes_to_the_pose():
    vertices, faces = icosphere(subdivisions=1)
    frames = vertices[None] + np.arange(10)[:, None, None] * np.array([0.01, 0.0, -0.02])
    closed = close_loop(Cycle(vertices, faces, frames.astype(np.float32), fps=24))
    np.testing.assert_allclose(closed.frames, np.broadcast_to(vertices, frames.shape), rtol=0,
                               atol=8.0 * EPS32 * np.abs(frames).max())


def test_closing_a_seamless_loop_changes_it_by_its_truncation_error_only():
    cycle, sway = drifting_sway()
    seamless = cycle.replace(frames=sway.astype(np.float32))
    closed = close_loop(seamless)
    frame_step = 2.0 * np.pi / cycle.frame_count
    assert np.abs(closed.frames - seamless.frames).max() <= 0.08 * 1.2 * frame_step ** 3
    # and the locomotion channel is left alone
    with_channel = seamless.replace(root_translation=np.ones((32, 3)), root_yaw=np.linspace(0, 1, 32))
    np.testing.assert_array_equal(close_loop(with_channel).root_yaw, with_channel.root_yaw)
