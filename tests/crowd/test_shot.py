"""Crowd shots: the rigid layer in the running shot, invariance, reproducibility, and standing on ground."""

import numpy as np
import pytest

from crowd.rigid import best_rotation, rigid_state
from crowd.scene import parse_scene

from .shot_assets import HEIGHT, write_blob_library


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    folder = tmp_path_factory.mktemp("blob")
    write_blob_library(folder / "blob")
    return folder


def _scene(library, characters, *, gravity=(0.0, 0.0, 0.0), colliders=(), frame_end=13, **solver):
    data = {"shot": {"name": "test", "frame_end": frame_end},
            "solver": {"gravity": list(gravity), "cache": str(library / "cache"), **solver},
            "defaults": {"asset": str(library / "blob"), "edge_length": 0.1},
            "character": list(characters), "collider": list(colliders)}
    return parse_scene(data, path=library / "scene.toml")


def _run(scene):
    from crowd.shot import Shot

    shot = Shot(scene)
    frames = []
    summary = shot.run(on_frame=lambda index, rows, frame: frames.append([r[1].copy() for r in rows]))
    return shot, summary, frames


def test_crowd_character_without_forces_stays_in_place_and_does_not_spin(library, taichi_f64):
    """No gravity, no contact: targeting exerts no net force or torque, so the centroid stays put and the
    best-fit orientation does not turn while the sway cycle plays and deforms the body."""
    from crowd.shot import Shot

    shot = Shot(_scene(library, [{"name": "a", "cycle": "sway"}]))
    masses = shot.model.host_mass
    records = []
    apply = shot.solver.apply_targets

    def recording(state, control, dt):  # momentum just before and after the targeting pass
        x0, v0 = state.positions(), state.velocities()
        apply(state, control, dt)
        records.append((x0, v0, state.positions(), state.velocities()))

    shot.solver.apply_targets = recording
    frames = []
    shot.run(on_frame=lambda index, rows, frame: frames.append(rows[0]))
    impulse_scale = max(np.abs(masses[:, None] * (after_v - v0)).sum() for x0, v0, _, after_v in records)
    assert impulse_scale > 1e-4  # the springs really act (the cycle deforms the body)
    for x0, v0, x1, v1 in records:
        dp = (masses[:, None] * (v1 - v0)).sum(axis=0)
        r = x0 - rigid_state(masses, x0, v0).centroid
        torque = (masses[:, None] * np.cross(r, v1 - v0)).sum(axis=0)
        assert np.abs(dp).max() <= 1e-9 * impulse_scale
        assert np.abs(torque).max() <= 1e-9 * impulse_scale * HEIGHT
    centroids = np.array([row[2] for row in frames])
    assert np.abs(centroids - centroids[0]).max() < 1e-9
    # Orientation against the animation at the same time (the cycle placed by the layout, never moved):
    # a deforming body with zero angular momentum may still turn a little ("falling cat"), but not spin.
    instance = shot.instances[0]
    angles = []
    for index, row in enumerate(frames):
        q, _ = instance.pose(index / 24.0)
        animated = instance.character.surface_positions(instance.placed_by_layout(q, q)[0]) + \
            instance.surface_detail(index / 24.0) @ instance.rotation.T
        R = best_rotation(np.ones(len(animated)), row[1], animated)
        angles.append(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    # The sway bends the body sideways; with no torque its angular momentum stays zero, so it wobbles
    # against the bend and is back on the animation when the cycle's shape is (after a period here).
    assert max(angles) < np.radians(6.0), np.degrees(angles)
    assert angles[-1] < np.radians(0.1), np.degrees(angles)
    assert max(row[3] for row in frames) < 0.05 * HEIGHT  # the shape follows the cycle


def test_a_push_moves_the_character_while_its_cycle_keeps_playing(library, taichi_f64):
    scene = _scene(library, [{"name": "a", "cycle": "sway", "velocity": [1.5, 0.0, 0.0]}], frame_end=9)
    shot, summary, frames = _run(scene)
    (row,) = summary["per_character"]
    assert row["displacement"] == pytest.approx(1.5 * 8 / 24.0, rel=1e-6)  # momentum is conserved exactly
    assert row["max_local_deviation"] < 0.05 * HEIGHT
    assert row["displacement"] > 10 * row["max_local_deviation"]


def test_moving_the_layout_rigidly_moves_the_result_rigidly(library, taichi_f64):
    _, _, here = _run(_scene(library, [{"name": "a", "cycle": "sway", "offset": 0.2}], frame_end=7))
    _, _, there = _run(_scene(library, [{"name": "a", "cycle": "sway", "offset": 0.2, "heading": 70.0,
                                         "position": [5.0, 1.0, -3.0]}], frame_end=7))
    t = np.radians(70.0)
    R = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    for a, b in zip(here, there):
        np.testing.assert_allclose(b[0], a[0] @ R.T + [5.0, 1.0, -3.0], rtol=0, atol=1e-9)


def test_two_runs_are_bitwise_equal_with_contact(library, taichi_f64):
    characters = [{"name": "a", "cycle": "sway", "velocity": [0.8, 0.0, 0.0]},
                  {"name": "b", "cycle": "sway", "position": [0.5, 0.0, 0.0], "offset": 0.3}]
    _, first_summary, first = _run(_scene(library, characters, frame_end=7))
    _, _, second = _run(_scene(library, characters, frame_end=7))
    assert first_summary["contacts"] > 0  # they collide
    for a, b in zip(first, second):
        for pa, pb in zip(a, b):
            assert np.array_equal(pa, pb)


def test_standing_on_the_ground_does_not_creep_or_sink(library, taichi_f64):
    """Under gravity on a ground plane the flesh carries the weight (targeting adds no net force): over two
    periods of its sway (1 s) the character settles by a small sag and rocks on its base, but neither drifts
    away nor keeps sinking. Measured: horizontal excursion at most 2.9 cm (its rocking is not locked to the
    sway's period), sag 0.9 cm after one period and 1.1 cm after two, 1.6 cm at most."""
    scene = _scene(library, [{"name": "a", "cycle": "sway"}], gravity=(0.0, -9.81, 0.0), frame_end=25,
                   colliders=[{"kind": "plane", "friction": 0.8}])
    _, summary, frames = _run(scene)
    centroids = np.array([f[0].mean(axis=0) for f in frames])
    horizontal = np.linalg.norm(centroids[:, [0, 2]] - centroids[0, [0, 2]], axis=1)
    settle = centroids[0, 1] - centroids[:, 1]
    assert horizontal.max() < 0.06 * HEIGHT
    assert settle.max() < 0.04 * HEIGHT
    assert abs(settle[24] - settle[12]) < 0.01 * HEIGHT  # not sinking further from one period to the next
    assert summary["per_character"][0]["max_local_deviation"] < 0.1 * HEIGHT


def test_poses_sampled_per_cycle_are_each_instance_pose_bit_for_bit(library, taichi_f64):
    """The substep samples each cycle once for all its characters (crowd.shot.instance_poses): the same bits as
    each character's own Instance.pose, mirrored, scaled and time-shifted ones included."""
    from crowd.shot import Shot, instance_poses

    shot = Shot(_scene(library, [{"name": "a", "cycle": "sway"},
                                 {"name": "b", "cycle": "sway", "offset": 0.13, "speed": 1.4, "position": [1.5, 0, 0]},
                                 {"name": "c", "cycle": "sway", "mirror": True, "position": [-1.5, 0, 0]}]))
    assert len({id(i.cycle) for i in shot.instances}) < len(shot.instances)  # some share a cycle
    for t in (0.0, 0.37, 1.9):
        for i, (q, u) in zip(shot.instances, instance_poses(shot.instances, t)):
            alone = i.pose(t)
            assert np.array_equal(q, alone[0]) and np.array_equal(u, alone[1]), (i.config.name, t)


def test_the_drive_of_every_character_in_one_upload_is_each_ones_own(library, taichi_f64):
    """Shot._drive: one rigid-state call and one upload for all driven characters; each gets k (p - c) - c_d v
    horizontally from its own rigid state, and an undriven character keeps its acceleration."""
    from crowd.shot import Shot

    shot = Shot(_scene(library, [
        {"name": "a", "cycle": "sway", "drive_stiffness": 2.0, "drive_damping": 0.5},
        {"name": "b", "cycle": "sway", "position": [1.5, 0, 0]},
        {"name": "c", "cycle": "sway", "position": [-1.5, 0, 1.0], "drive_stiffness": 3.0}]))
    rng = np.random.default_rng(4)
    model, control = shot.model, shot.model.control()
    x = model.host_rest_positions + 0.1 * rng.standard_normal((model.vertex_count, 3))
    v = rng.standard_normal((model.vertex_count, 3))
    control.set_body_acceleration(1, (0.25, -0.5, 1.0))
    shot._drive(control, x, v, model.host_mass)
    got = control.body_acceleration.to_numpy()
    for i in shot.instances:
        s, rows = i.config.settings, i.vertex_slice
        if not (s.drive_stiffness or s.drive_damping):
            np.testing.assert_array_equal(got[i.body], [0.25, -0.5, 1.0])
            continue
        rigid = rigid_state(model.host_mass[rows], x[rows], v[rows])
        want = s.drive_stiffness * (np.asarray(i.config.position) - rigid.centroid) - s.drive_damping * rigid.velocity
        want[1] = 0.0
        np.testing.assert_allclose(got[i.body], want, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="set_body_accelerations"):
        control.set_body_accelerations([0, 7], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
