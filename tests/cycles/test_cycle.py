"""Cycle validation and sampling by time: authored frames, finite differences, analytic motion, loops, clamps."""

import subprocess
import sys

import numpy as np
import pytest

from cycles import Cycle

from .shapes import icosphere, moving_cycle

INTERPOLATIONS = ("linear", "catmull_rom")


def wobble_cycle(*, frame_count=7, fps=30.0, loop=True) -> Cycle:
    """A sphere whose vertices follow different smooth, non-periodic paths (so no frame repeats)."""
    vertices, faces = icosphere(subdivisions=1)
    k = np.arange(frame_count)[:, None, None]
    frames = vertices[None] * (1.0 + 0.2 * np.sin(0.9 * k + vertices[None, :, :1])) + 0.05 * k ** 1.5
    return Cycle(vertices, faces, frames.astype(np.float32), fps=fps, loop=loop, name="wobble")


# ---------------------------------------------------------------------------------------------- validation

def test_valid_cycle_fields_and_read_only_arrays():
    cycle = wobble_cycle(frame_count=5, fps=24)
    assert (cycle.vertex_count, cycle.face_count, cycle.frame_count) == (42, 80, 5)
    assert cycle.frames.dtype == np.float32 and cycle.rest_vertices.dtype == np.float64
    assert cycle.faces.dtype == np.int64
    assert cycle.duration == pytest.approx(5 / 24)
    assert cycle.replace(loop=False).duration == pytest.approx(4 / 24)
    with pytest.raises(ValueError):
        cycle.frames[0, 0, 0] = 1.0


@pytest.mark.parametrize("change, message", [
    ({"frames": np.zeros((3, 41, 3))}, "frames has 41 vertices, expected 42 (the rest surface's vertex count)"),
    ({"frames": np.zeros((1, 42, 3))}, "frames has 1 frame(s), expected at least 2"),
    ({"frames": np.zeros((3, 42, 2))}, "frames must have shape (frame_count, vertex_count, 3)"),
    ({"frames": np.full((3, 42, 3), np.nan)}, "frames must be finite"),
    ({"frames": np.full((3, 42, 3), 1e39)}, "frames must be finite"),
    ({"rest_vertices": np.full((42, 3), np.inf)}, "rest_vertices must be finite"),
    ({"rest_vertices": np.zeros((42, 2))}, "rest_vertices must have shape (vertex_count, 3)"),
    ({"faces": np.array([[0, 1, 42]])}, "faces[0] has vertex index 42, expected 0 <= index < 42"),
    ({"faces": np.array([[0, 1, -1]])}, "faces[0] has vertex index -1"),
    ({"faces": np.array([[0.0, 1.0, 2.0]])}, "faces must hold integer vertex indices"),
    ({"faces": np.zeros((0, 3), dtype=int)}, "faces must have shape (face_count, 3) with face_count >= 1"),
    ({"fps": 0.0}, "fps must be finite and > 0, got 0.0"),
    ({"fps": -24.0}, "fps must be finite and > 0"),
    ({"fps": float("nan")}, "fps must be finite and > 0"),
    ({"fps": float("inf")}, "fps must be finite and > 0"),
    ({"fps": "fast"}, "fps must be a number"),
    ({"loop": 1}, "loop must be True or False"),
    ({"name": ""}, "name must be a non-empty string"),
    ({"root_translation": np.zeros((3, 3))}, "root_translation and root_yaw must be given together"),
    ({"root_translation": np.zeros((4, 3)), "root_yaw": np.zeros(3)}, "root_translation has 4 frames, expected 3"),
    ({"root_translation": np.zeros((3, 2)), "root_yaw": np.zeros(3)},
     "root_translation must have shape (frame_count, 3)"),
    ({"root_translation": np.zeros((3, 3)), "root_yaw": np.zeros((3, 1))}, "root_yaw must have shape (frame_count,)"),
    ({"root_translation": np.zeros((3, 3)), "root_yaw": np.array([0, np.nan, 0])}, "root_yaw must be finite"),
])
def test_validation_errors_name_the_field(change, message):
    vertices, faces = icosphere(subdivisions=1)
    fields = {"rest_vertices": vertices, "faces": faces, "frames": np.repeat(vertices[None], 3, axis=0),
              "fps": 24.0, "loop": True, "name": "walk"}
    fields.update(change)
    with pytest.raises(ValueError) as error:
        Cycle(fields.pop("rest_vertices"), fields.pop("faces"), fields.pop("frames"), **fields)
    assert message in str(error.value)


def test_sampling_option_errors():
    cycle = wobble_cycle()
    with pytest.raises(ValueError, match="interpolation must be one of linear, catmull_rom, got 'cubic'"):
        cycle.sample(0.1, interpolation="cubic")
    with pytest.raises(ValueError, match="times must be finite"):
        cycle.sample_many([0.0, np.nan])
    with pytest.raises(ValueError, match="time must be a scalar"):
        cycle.sample(np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match=r"times must have shape \(time_count,\)"):
        cycle.sample_many(np.zeros((2, 2)))


def test_package_imports_no_taichi_no_project_package_no_heavy_optional():
    code = ("import sys, cycles\n"
            "bad = [m for m in ('taichi', 'fem', 'crowd', 'collision', 'h5py', 'pxr', 'trimesh', 'meshio')"
            " if m in sys.modules]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------------------------------------------ sampling

@pytest.mark.parametrize("loop", [True, False])
@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_sample_at_authored_frame_times_is_the_frame_exactly(loop, interpolation):
    # fps = 30: k / 30 * 30 is not always k in floating point, so this also covers the snap to frames.
    cycle = wobble_cycle(fps=30.0, loop=loop)
    for i_frame in range(cycle.frame_count):
        sample = cycle.sample(i_frame / 30.0, interpolation=interpolation)
        np.testing.assert_array_equal(sample, cycle.frames[i_frame].astype(np.float64))
    many = cycle.sample_many(np.arange(cycle.frame_count) / 30.0, interpolation=interpolation)
    np.testing.assert_array_equal(many, cycle.frames)


def test_linear_sample_between_frames_is_the_blend():
    cycle = wobble_cycle()
    frames = cycle.frames.astype(np.float64)
    np.testing.assert_allclose(cycle.sample(2.25 / cycle.fps), 0.75 * frames[2] + 0.25 * frames[3],
                               rtol=0, atol=1e-14)
    # A loop's last frame blends back into frame 0.
    np.testing.assert_allclose(cycle.sample((cycle.frame_count - 0.5) / cycle.fps), 0.5 * (frames[-1] + frames[0]),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_linearly_moving_cycle_has_the_constant_velocity(interpolation):
    cycle, velocity = moving_cycle(loop=False)
    start = cycle.frames[0].astype(np.float64)
    times = np.linspace(0.0, cycle.duration, 41)
    velocities = cycle.velocity_many(times, interpolation=interpolation)
    np.testing.assert_allclose(velocities, np.broadcast_to(velocity, velocities.shape), rtol=0, atol=1e-12)
    expected = start[None] + times[:, None, None] * velocity
    np.testing.assert_allclose(cycle.sample_many(times, interpolation=interpolation), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_linearly_moving_loop_has_the_constant_velocity_away_from_the_seam(interpolation):
    cycle, velocity = moving_cycle(frame_count=8, loop=True)
    # Segments whose taps do not reach across the seam (where a loop blends back into frame 0).
    first, last = (0, cycle.frame_count - 1) if interpolation == "linear" else (1, cycle.frame_count - 2)
    times = np.linspace(first, last, 29)[:-1] / cycle.fps
    velocities = cycle.velocity_many(times, interpolation=interpolation)
    np.testing.assert_allclose(velocities, np.broadcast_to(velocity, velocities.shape), rtol=0, atol=1e-12)


@pytest.mark.parametrize("loop", [True, False])
def test_catmull_rom_velocity_matches_central_differences_over_a_step_sweep(loop):
    cycle = wobble_cycle(loop=loop)
    times = np.array([0.37, 1.61, 3.93, 5.12]) / cycle.fps
    velocity = cycle.velocity_many(times, interpolation="catmull_rom")
    assert np.abs(velocity).max() > 0.1
    errors = []
    for step in (1e-2, 1e-3, 1e-4) / np.float64(cycle.fps):
        difference = (cycle.sample_many(times + step, interpolation="catmull_rom")
                      - cycle.sample_many(times - step, interpolation="catmull_rom")) / (2.0 * step)
        errors.append(np.abs(difference - velocity).max())
    # Central differences of a cubic are exact up to the cubic term: the error falls 100x per 10x step.
    assert errors[0] < 1e-3 * np.abs(velocity).max()
    assert errors[1] < 0.02 * errors[0] and errors[2] < 0.02 * errors[1]


def test_linear_velocity_matches_central_differences_and_frame_differences():
    cycle = wobble_cycle()
    frames = cycle.frames.astype(np.float64)
    for i_frame, fraction in [(0, 0.5), (2, 0.3), (5, 0.81)]:
        time = (i_frame + fraction) / cycle.fps
        velocity = cycle.velocity(time)
        expected = (frames[i_frame + 1] - frames[i_frame]) * cycle.fps
        assert np.abs(expected).max() > 0.1
        np.testing.assert_allclose(velocity, expected, rtol=1e-12, atol=1e-12)
        for step in (1e-3, 1e-5, 1e-7) / np.float64(cycle.fps):
            difference = (cycle.sample(time + step) - cycle.sample(time - step)) / (2.0 * step)
            # Exact within a segment but for round-off, which grows as 1 / step.
            np.testing.assert_allclose(difference, velocity, rtol=0, atol=1e-14 / step)


def test_catmull_rom_follows_a_sampled_sine_to_its_truncation_error():
    """An independent reference: 48 frames of a sine; the spline and its derivative stay within the
    third-order truncation bounds of the true curve."""
    frame_count, fps, amplitude = 48, 24.0, 0.1
    vertices, faces = icosphere(subdivisions=1)
    omega = 2.0 * np.pi * fps / frame_count
    k = np.arange(frame_count)
    frames = vertices[None] + amplitude * np.sin(omega * k / fps)[:, None, None] * np.array([1.0, 0.5, 0.0])
    cycle = Cycle(vertices, faces, frames.astype(np.float32), fps=fps, loop=True)
    times = (np.arange(200) + 0.37) / 200 * cycle.duration
    direction = np.array([1.0, 0.5, 0.0])
    exact = vertices[None] + amplitude * np.sin(omega * times)[:, None, None] * direction
    exact_velocity = amplitude * omega * np.cos(omega * times)[:, None, None] * direction
    h = 1.0 / fps
    assert np.abs(cycle.sample_many(times, interpolation="catmull_rom") - exact).max() < amplitude * (omega * h) ** 3
    velocity_error = np.abs(cycle.velocity_many(times, interpolation="catmull_rom") - exact_velocity).max()
    assert velocity_error < amplitude * omega * (omega * h) ** 2


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_loop_wraps_seamlessly(interpolation):
    cycle = wobble_cycle(loop=True)
    period = cycle.frame_count / cycle.fps
    assert cycle.duration == pytest.approx(period)
    np.testing.assert_array_equal(cycle.sample(period, interpolation=interpolation),
                                  cycle.sample(0.0, interpolation=interpolation))
    times = np.array([0.1, 0.77, 3.3]) / cycle.fps
    for shift in (period, 3 * period, -period):
        np.testing.assert_allclose(cycle.sample_many(times + shift, interpolation=interpolation),
                                   cycle.sample_many(times, interpolation=interpolation), rtol=0, atol=1e-12)
    np.testing.assert_allclose(cycle.sample(-0.2 / cycle.fps, interpolation=interpolation),
                               cycle.sample(period - 0.2 / cycle.fps, interpolation=interpolation), rtol=0,
                               atol=1e-12)


def test_catmull_rom_velocity_is_continuous_across_the_seam():
    cycle = wobble_cycle(loop=True)
    period = cycle.duration
    at_seam = cycle.velocity(0.0, interpolation="catmull_rom")
    assert np.abs(at_seam).max() > 0.1
    gaps = []
    for epsilon in (1e-3, 1e-5, 1e-7):
        before = cycle.velocity(period - epsilon, interpolation="catmull_rom")
        after = cycle.velocity(epsilon, interpolation="catmull_rom")
        gaps.append(max(np.abs(before - at_seam).max(), np.abs(after - at_seam).max()))
    # The jump shrinks with epsilon (the velocity is continuous), linearly: the acceleration is finite.
    assert gaps[1] < 0.02 * gaps[0] and gaps[2] < 1e-3 * gaps[0]
    # The linear loop, by contrast, has a velocity jump at the seam: the test above is not vacuous.
    assert np.abs(cycle.velocity(period - 1e-7) - cycle.velocity(1e-7)).max() > 0.1


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_non_loop_clamps_and_stops(interpolation):
    cycle = wobble_cycle(loop=False)
    frames = cycle.frames.astype(np.float64)
    np.testing.assert_array_equal(cycle.sample(-1.0, interpolation=interpolation), frames[0])
    np.testing.assert_array_equal(cycle.sample(cycle.duration + 1.0, interpolation=interpolation), frames[-1])
    np.testing.assert_array_equal(cycle.sample(cycle.duration, interpolation=interpolation), frames[-1])
    assert not np.any(cycle.velocity(-0.5, interpolation=interpolation))
    assert not np.any(cycle.velocity(cycle.duration + 0.5, interpolation=interpolation))
    assert np.abs(cycle.velocity(cycle.duration, interpolation=interpolation)).max() > 0.1


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_scalar_and_vectorised_sampling_agree(interpolation):
    cycle = wobble_cycle()
    times = np.array([-0.3, 0.0, 0.05, 0.1234, 0.2])
    many = cycle.sample_many(times, interpolation=interpolation)
    many_velocity = cycle.velocity_many(times, interpolation=interpolation)
    assert many.shape == (5, cycle.vertex_count, 3) and many.dtype == np.float64
    for i_time, time in enumerate(times):
        np.testing.assert_array_equal(cycle.sample(time, interpolation=interpolation), many[i_time])
        np.testing.assert_array_equal(cycle.velocity(time, interpolation=interpolation), many_velocity[i_time])


@pytest.mark.parametrize("loop", [True, False])
@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
def test_positions_and_velocities_together_are_the_separate_samples_bit_for_bit(loop, interpolation):
    """sample_frames_and_velocities (one computation of the taps, used for every crowd pose) gives exactly
    what sample_frames and sample_frame_velocities give, inside, at authored times, past a seam and clamped."""
    from cycles.sampling import sample_frame_velocities, sample_frames, sample_frames_and_velocities

    cycle = wobble_cycle(loop=loop)
    for t in (0.0, 0.37 / cycle.fps, 3.0 / cycle.fps, 6.9 / cycle.fps, 9.2 / cycle.fps, -0.4 / cycle.fps):
        options = dict(fps=cycle.fps, loop=loop, interpolation=interpolation)
        q, u = sample_frames_and_velocities(cycle.frames, np.array([t]), **options)
        assert np.array_equal(q, sample_frames(cycle.frames, np.array([t]), **options))
        assert np.array_equal(u, sample_frame_velocities(cycle.frames, np.array([t]), **options))
        assert q.shape == u.shape == (1,) + cycle.frames.shape[1:]
