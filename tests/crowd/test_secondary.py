"""Secondary-motion mode: a bar that follows its animation, bends, takes blows and recovers."""

import numpy as np
import pytest

from crowd.animation import check_animation
from crowd.character import conforming_character
from crowd.secondary import PaintSpec, SecondarySettings, SecondarySimulation
from crowd.targeting import TargetTrack
from fem.generators import bcc_tet_mesh
from fem.paint import Brush

LENGTH = 0.8  # the bar spans x in [0, 0.8], y and z in [-0.1, 0.1] [m]
FPS = 24.0


@pytest.fixture(scope="module")
def bar():
    return conforming_character(bcc_tet_mesh((4, 1, 1), spacing=0.2, origin=(0.0, -0.1, -0.1)), name="bar")


@pytest.fixture(scope="module")
def simulation(bar, taichi_f64):
    """One arena for the bar (kernels compile once), springs at 20 rad/s."""
    return SecondarySimulation(bar, SecondarySettings(youngs_modulus=5e4, target_stiffness=400.0,
                                                      target_damping=40.0))


def _bend(points, angle):
    """Bend the bar about its x = 0 end into a circular arc of total ``angle`` [rad] toward +y (a non-affine
    map that keeps the centre line's length)."""
    if angle < 1e-12:
        return points.copy()
    radius = LENGTH / angle
    a = points[:, 0] / radius
    r = radius - points[:, 1]
    return np.stack([r * np.sin(a), radius - r * np.cos(a), points[:, 2]], axis=1)


def _held(bar, seconds, pose=None):
    pose = bar.rest_surface if pose is None else pose
    return check_animation(np.repeat(pose[None], int(round(seconds * FPS)) + 1, axis=0), FPS,
                           surface_count=bar.surface_count, source="held")


def test_bending_cycle_rest_state_control_reduces_deviation_5x(bar, simulation):
    """A limb bent 90 degrees and back over 2 s: with the rest state following the pose the springs only
    carry the motion; without it they also fight the bar's elasticity."""
    duration = 2.0
    times = np.arange(int(duration * FPS) + 1) / FPS
    frames = np.stack([_bend(bar.rest_surface, 0.5 * np.pi * np.sin(np.pi * t / duration) ** 2) for t in times])
    animation = check_animation(frames, FPS, surface_count=bar.surface_count, source="bend")
    with_rest = simulation.run(animation, rest_state=True)
    without = simulation.run(animation, rest_state=False)
    ratio = without["rms_deviation_mean"] / with_rest["rms_deviation_mean"]
    # Measured: 2.3 mm against 20.5 mm mean RMS (8.9x) at 400 / s^2.
    assert ratio >= 5.0, (with_rest["rms_deviation_mean"], without["rms_deviation_mean"])
    assert with_rest["per_frame"][0]["max_deviation"] == 0.0  # it starts on the animation's first pose
    # Back at the straight pose, at rest: the bar is back on the animation.
    assert with_rest["final_max_deviation"] < 0.01 * LENGTH


def test_a_blow_deforms_the_bar_then_it_returns_to_the_animation(bar, simulation):
    """A 4 m/s kick to the free end while the animation holds still: the end swings out by more than 10% of
    the bar's length, and the deviation decays back to (almost) nothing."""
    kick = np.zeros((bar.mesh.vertex_count, 3))
    kick[bar.mesh.vertices[:, 0] > 0.55, 1] = 4.0
    report = simulation.run(_held(bar, 2.0), velocity_kick=(1, kick), target_damping=10.0)
    deviation = np.array([r["max_deviation"] for r in report["per_frame"]])
    assert deviation[:2].max() < 1e-12  # held, untouched: on the pose to round-off
    assert deviation.max() >= 0.1 * LENGTH
    assert deviation[-1] < 2e-3 * deviation.max()
    # Decay: the late envelope is far below the early one (spring damping c = 10 / s).
    assert deviation[-12:].max() < 0.05 * deviation[:12].max()


def test_an_abrupt_stop_overshoots_and_settles(bar, simulation):
    """The animation glides at 3 m/s, then stops dead: the flesh carries on past the pose (follow-through)
    and settles back."""
    times = np.arange(int(1.5 * FPS) + 1) / FPS
    offset = 3.0 * np.minimum(times, 0.5)
    frames = bar.rest_surface[None] + offset[:, None, None] * np.array([1.0, 0.0, 0.0])
    report = simulation.run(check_animation(frames, FPS, surface_count=bar.surface_count, source="stop"),
                            target_damping=10.0)
    deviation = np.array([r["max_deviation"] for r in report["per_frame"]])
    gliding = deviation[(times > 0.1) & (times < 0.49)]
    assert gliding.max() < 1e-3 * LENGTH  # constant velocity: the springs' velocity target keeps it exact
    assert deviation.max() >= 0.1 * LENGTH
    assert deviation[-1] < 0.01 * deviation.max()


def test_held_pose_stays_put_and_gains_are_painted(bar, taichi_f64):
    """A held non-physical pose (bent 60 degrees, then twisted) with rest-state control and springs painted
    to zero on half of the bar: the pose is matched even where nothing pulls, because the rest state holds
    the shape."""
    twisted = _bend(bar.rest_surface, np.pi / 3)
    angle = 0.6 * bar.rest_surface[:, 0]
    c, s = np.cos(angle), np.sin(angle)
    twisted = np.stack([twisted[:, 0], c * twisted[:, 1] - s * twisted[:, 2],
                        s * twisted[:, 1] + c * twisted[:, 2]], axis=1)
    half = Brush(shape="box", center=(0.6, 0.0, 0.0), half_extents=(0.25, 0.25, 0.25), value=0.0, mode="set")
    settings = SecondarySettings(youngs_modulus=5e4, target_stiffness=400.0, target_damping=40.0,
                                 paint={"target_stiffness": PaintSpec(brushes=(half,)),
                                        "target_damping": PaintSpec(brushes=(half,))})
    sim = SecondarySimulation(bar, settings)
    stiffness = sim.paint["target_stiffness"]
    x = bar.mesh.vertices[:, 0]
    assert np.all(stiffness[x >= 0.4] == 0.0) and np.all(stiffness[x < 0.35] == 400.0)
    report = sim.run(_held(bar, 1.0, pose=twisted))
    assert report["max_deviation"] <= 1e-3 * LENGTH, report["max_deviation"]


def test_target_track_interpolates_extended_frames(bar):
    """Targets at frame times are the extended frames exactly; between them the extension of the sampled
    surface (the extension is linear, so the order does not matter); rest state identity at rest."""
    frames = np.stack([_bend(bar.rest_surface, a) for a in (0.0, 0.4, 0.9, 0.3)])
    track = TargetTrack(bar, frames, fps=FPS, interpolation="catmull_rom")
    # rest + (frame - rest): exact up to one rounding.
    np.testing.assert_allclose(track.positions(2 / FPS)[bar.surface_vertices], frames[2], rtol=0, atol=1e-15)
    t = 1.37 / FPS
    direct = bar.mesh.vertices + bar.extension.extend(track.surface(t) - bar.rest_surface)
    np.testing.assert_allclose(track.positions(t), direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(track.rest_stretch_inverse(0.0), np.broadcast_to(np.eye(3), (bar.mesh.tet_count,
                                                                                               3, 3)), atol=1e-12)
    # Velocity is the time derivative of the positions (central difference of the Catmull-Rom curve).
    h = 1e-6
    fd = (track.positions(t + h) - track.positions(t - h)) / (2 * h)
    np.testing.assert_allclose(track.velocities(t), fd, rtol=0, atol=1e-6)


def test_a_blow_up_stops_at_its_frame_naming_the_bar_and_its_tets(bar, simulation):
    """A kick far beyond any character's speed (3 km/s, undamped: about 2 km/s a frame later, above
    run_checks.BLOWUP_SPEED) right after the third frame: the run stops after simulating the fourth with
    crowd's blow-up error (exit status 3), naming the bar, that frame (1-based, as the output files) and its
    three worst tets, after the first three frames were handed out."""
    from crowd.run_checks import BLOWUP_SPEED, SimulationBlowUp

    written = []
    with pytest.raises(SimulationBlowUp) as caught:
        simulation.run(_held(bar, 0.5), velocity_kick=(2, (0.0, 3000.0, 0.0)), target_damping=0.0,
                       on_frame=lambda index, points, row: written.append(index))
    error = caught.value
    assert BLOWUP_SPEED == 500.0 and error.exit_status == 3
    assert error.character == "bar" and error.frame == 4 and written == [0, 1, 2]
    assert len(error.worst_tets) == 3 and "bar: the simulation blew up at frame 4" in str(error)
    assert "m/s, above 500 m/s" in str(error) and "the frames before frame 4 are intact" in str(error)


def test_a_step_the_cfl_cannot_afford_stops_instead_of_hanging(bar, taichi_f64):
    """A material far too stiff for its density needs more than run_checks.MAX_SUBSTEPS_PER_FRAME substeps
    per frame: refused at the first simulated frame rather than running for hours."""
    from crowd.run_checks import SimulationBlowUp

    stiff = SecondarySimulation(bar, SecondarySettings(youngs_modulus=1e12, density=1.0))
    with pytest.raises(SimulationBlowUp, match="bar: the simulation blew up at frame 2 .*more than 20000") as caught:
        stiff.run(_held(bar, 0.25))
    assert caught.value.frame == 2
