"""The rigid layer: rigid state, Kabsch, and the placement that makes targeting exert no net force or torque."""

import numpy as np
import pytest

from crowd.rigid import best_rotation, place_animation, rigid_state


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture
def body():
    rng = np.random.default_rng(11)
    pose = rng.normal(size=(400, 3)) * [0.3, 0.8, 0.2] + [0.0, 0.9, 0.0]  # a humanoid-ish blob [m]
    masses = rng.uniform(0.5, 2.0, 400)
    return rng, pose, masses


def test_rigid_state_against_direct_sums(body):
    rng, x, m = body
    v = rng.normal(size=x.shape)
    s = rigid_state(m, x, v)
    c = (m[:, None] * x).sum(0) / m.sum()
    np.testing.assert_allclose(s.centroid, c, rtol=1e-14)
    np.testing.assert_allclose(s.momentum, (m[:, None] * v).sum(0), rtol=1e-13)
    # Inertia from its definition sum m (|r|^2 1 - r r^T), and L = I omega for a rigid spin.
    r = x - c
    inertia = sum(mi * (ri @ ri * np.eye(3) - np.outer(ri, ri)) for mi, ri in zip(m, r))
    np.testing.assert_allclose(s.inertia, inertia, rtol=1e-12)
    moment = sum(mi * np.cross(ri, vi) for mi, ri, vi in zip(m, r, v))  # L from its definition, row by row
    np.testing.assert_allclose(s.angular_momentum, moment, rtol=1e-12, atol=1e-13 * np.abs(moment).max())
    omega = np.array([0.3, -1.2, 0.7])
    spin = rigid_state(m, x, np.cross(omega, r) + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(spin.angular_velocity, omega, rtol=1e-10)
    np.testing.assert_allclose(spin.velocity, [1.0, 2.0, 3.0], rtol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 0.4, 2.0, np.pi - 1e-3])
def test_kabsch_recovers_known_rotations(body, angle):
    _, pose, m = body
    R = _rotation([0.3, 1.0, -0.5], angle)
    x = pose @ R.T + [4.0, -2.0, 1000.0]  # far from the origin: float64 host frames
    np.testing.assert_allclose(best_rotation(m, x, pose), R, atol=1e-11)


def test_kabsch_is_reflection_safe_on_planar_and_mirrored_sets(body):
    rng, pose, m = body
    planar = pose * [1.0, 1.0, 0.0]  # all points in z = 0: one singular value is zero
    R = _rotation([1.0, 2.0, 0.5], 0.8)
    found = best_rotation(m, planar @ R.T, planar)
    assert np.linalg.det(found) == pytest.approx(1.0)
    np.testing.assert_allclose(found @ planar.T, R @ planar.T, atol=1e-10)
    mirrored = pose * [-1.0, 1.0, 1.0]  # a mirror image has no rotation onto the pose: still a rotation
    assert np.linalg.det(best_rotation(m, mirrored, pose)) == pytest.approx(1.0)


def test_yaw_only_extracts_the_heading_of_a_tilted_body(body):
    _, pose, m = body
    R = _rotation([0, 1, 0], 0.9) @ _rotation([1, 0, 0], 0.2)  # yaw 0.9 rad after a 0.2 rad lean
    yaw = best_rotation(m, pose @ R.T, pose, yaw_only=True)
    np.testing.assert_allclose(yaw, _rotation([0, 1, 0], 0.9), atol=0.03)
    assert yaw[1, 1] == 1.0 and np.linalg.det(yaw) == pytest.approx(1.0)
    pure = best_rotation(m, pose @ _rotation([0, 1, 0], -2.5).T, pose, yaw_only=True)
    np.testing.assert_allclose(pure, _rotation([0, 1, 0], -2.5), atol=1e-12)


def _spring_impulses(m, x, v, a, u, k, c, dt):
    """The fem target-spring pass (backward Euler, closed form) as momentum changes m delta (n, 3)."""
    delta = -dt * (k * (x - a) + c * (v - u)) / (1.0 + dt * c + dt * dt * k)
    return m[:, None] * delta


def test_placed_targets_exert_no_net_force_or_torque(body):
    rng, pose, m = body
    # The simulation: the pose deformed non-rigidly, rotated, moving and spinning.
    R = _rotation([0.2, 1.0, 0.1], 1.1)
    x = (pose + 0.05 * rng.normal(size=pose.shape)) @ R.T + [10.0, 0.5, -3.0]
    v = rng.normal(size=pose.shape) + np.cross([0.1, 0.8, -0.3], x - x.mean(0))
    pose_velocity = 0.3 * rng.normal(size=pose.shape)  # the cycle's own motion
    placed = place_animation(m, x, v, pose, pose_velocity)
    s = placed.rigid
    r = x - s.centroid
    scale_p = np.abs(m[:, None] * v).sum()
    np.testing.assert_allclose((m[:, None] * placed.velocities).sum(0), s.momentum, atol=1e-12 * scale_p)
    np.testing.assert_allclose((m[:, None] * np.cross(r, placed.velocities)).sum(0), s.angular_momentum,
                               atol=1e-12 * np.abs(m[:, None] * np.cross(r, v)).sum())
    impulses = _spring_impulses(m, x, v, placed.positions, placed.velocities, 900.0, 30.0, 1e-3)
    scale = np.abs(impulses).sum()
    assert scale > 0.0
    assert np.abs(impulses.sum(0)).max() <= 1e-9 * scale
    assert np.abs(np.cross(r, impulses).sum(0)).max() <= 1e-9 * np.abs(np.cross(r, impulses)).sum()
    # Without the matching the same springs push and twist the character.
    unmatched = place_animation(m, x, v, pose, pose_velocity, match_momentum=False)
    wrong = _spring_impulses(m, x, v, unmatched.positions, unmatched.velocities, 900.0, 30.0, 1e-3)
    assert np.abs(wrong.sum(0)).max() > 1e-3 * scale


def test_placement_is_invariant_to_moving_the_animation_rigidly(body):
    """Where the animation itself stands and faces changes nothing: only its shape matters."""
    rng, pose, m = body
    x = pose + 0.03 * rng.normal(size=pose.shape) + [0.0, 0.0, 5.0]
    v = rng.normal(size=pose.shape)
    pose_velocity = rng.normal(size=pose.shape)
    first = place_animation(m, x, v, pose, pose_velocity)
    R = _rotation([0.5, 0.2, 1.0], 2.2)
    moved = place_animation(m, x, v, pose @ R.T + [7.0, 1.0, -2.0], pose_velocity @ R.T)
    np.testing.assert_allclose(moved.positions, first.positions, atol=1e-11)
    np.testing.assert_allclose(moved.velocities, first.velocities, atol=1e-11)


def test_matching_changes_only_the_rigid_part_of_the_velocities(body):
    rng, pose, m = body
    x = pose + 0.02 * rng.normal(size=pose.shape)
    pose_velocity = rng.normal(size=pose.shape)
    placed = place_animation(m, x, rng.normal(size=pose.shape), pose, pose_velocity)
    free = place_animation(m, x, np.zeros_like(x), pose, pose_velocity, match_momentum=False)

    def deformation_part(u):
        s = rigid_state(m, x, u)
        return u - s.velocity - np.cross(s.angular_velocity, x - s.centroid)

    np.testing.assert_allclose(deformation_part(placed.velocities), deformation_part(free.velocities), atol=1e-12)


def test_inactive_vertices_do_not_take_part(body):
    rng, pose, m = body
    x = pose.copy()
    v = np.zeros_like(x)
    v[:10] = 50.0  # pinned vertices moving fast must not drag the animation's momentum
    active = np.ones(len(x), bool)
    active[:10] = False
    placed = place_animation(m, x, v, pose, np.zeros_like(x), active=active)
    np.testing.assert_allclose(placed.velocities, 0.0, atol=1e-12)


def test_many_characters_at_once_give_each_one_its_own_bits(body):
    """place_animations on characters stored one after another: each gets exactly what it gets alone (the
    shot places every crowd character in one call, and an MPI rank holds only some of them)."""
    from crowd.rigid import place_animations

    rng, pose, m = body
    sizes, yaw = (400, 137, 260), (False, True, False)
    bodies = []
    for n, k in enumerate(sizes):
        R = _rotation([0.2, 1.0, 0.1 * n], 0.5 + n)
        p = pose[:k] * (1.0 + 0.1 * n)
        x = (p + 0.05 * rng.normal(size=p.shape)) @ R.T + [3.0 * n, 0.5, -1.0]
        bodies.append((m[:k], x, rng.normal(size=p.shape), p, 0.3 * rng.normal(size=p.shape)))
    starts = np.cumsum([0, *sizes])
    positions, velocities, rotations, states = place_animations(
        *(np.concatenate([b[j] for b in bodies]) for j in range(5)), starts, yaw_only=np.array(yaw))
    for n, (b, y) in enumerate(zip(bodies, yaw)):
        alone = place_animation(*b, yaw_only=y)
        rows = slice(starts[n], starts[n + 1])
        assert np.array_equal(positions[rows], alone.positions), n
        assert np.array_equal(velocities[rows], alone.velocities), n
        assert np.array_equal(rotations[n], alone.rotation), n
        assert np.array_equal(states.angular_momentum[n], alone.rigid.angular_momentum), n
    assert rotations[1][1, 1] == 1.0  # the yaw-only one turned about +y only
    with pytest.raises(ValueError, match="starts"):
        place_animations(m, pose, pose, pose, pose, [0, 10, 10, len(m)], yaw_only=np.zeros(3, bool))
