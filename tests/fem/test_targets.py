"""Target springs (fem-anchors 2.3): per-vertex, mass-proportional, backward Euler in closed form.

A rigidly translated tet has F = I and uniform velocities, so elastic and damping forces vanish exactly and
each vertex follows the spring alone: its discrete trajectory must equal the backward-Euler recurrence, and
converge (first order in dt) to the continuous damped oscillator; any stiffness stays finite and stiff springs
land on the target.
"""

import numpy as np
import pytest

from fem.generators import box_tet_mesh
from fem.materials import Corotated


def _single_tet_body():
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mesh = box_tet_mesh((1, 1, 1), (0.1, 0.1, 0.1))
    builder = ModelBuilder()
    builder.add_body(mesh, Corotated(youngs_modulus=1e4, poisson_ratio=0.3), damping=0.01)
    model = builder.finalize()
    return mesh, model, Solver(model, gravity=(0.0, 0.0, 0.0))


def _run(k, c, dt, steps, offset=np.array([0.05, -0.02, 0.01])):
    mesh, model, solver = _single_tet_body()
    state, control = model.state(), model.control()
    control.set_targets(positions=mesh.vertices + offset, velocities=np.zeros(mesh.vertices.shape),
                        stiffness=k, damping=c)
    xs, vs = [], []
    for _ in range(steps):
        solver.step(state, state, control, dt)
        xs.append(state.positions() - mesh.vertices)
        vs.append(state.velocities())
    return np.array(xs), np.array(vs), offset


def test_spring_follows_the_backward_euler_recurrence(taichi_f64):
    k, c, dt, steps = 400.0, 4.0, 1e-3, 200
    xs, vs, offset = _run(k, c, dt, steps)
    # Independent recurrence on e = x - x*: [e, v]_{n+1} = A^-1 [e, v]_n with A = [[1, -dt], [dt k, 1 + dt c]].
    A_inv = np.linalg.inv(np.array([[1.0, -dt], [dt * k, 1.0 + dt * c]]))
    state = np.array([-offset, np.zeros(3)])
    expected = []
    for _ in range(steps):
        state = A_inv @ state
        expected.append(state.copy())
    expected = np.array(expected)
    assert np.abs(xs[:, 0] - offset).max() > 0.01  # it really moved
    for corner in range(xs.shape[1]):
        np.testing.assert_allclose(xs[:, corner] - offset, expected[:, 0], atol=1e-14)
        np.testing.assert_allclose(vs[:, corner], expected[:, 1], atol=1e-12)


def test_spring_converges_to_the_damped_oscillator(taichi_f64):
    k, c, t_end = 400.0, 4.0, 0.2  # omega0 = 20 rad/s, zeta = c / (2 omega0) = 0.1
    omega0, zeta = np.sqrt(k), c / (2.0 * np.sqrt(k))
    omega_d = omega0 * np.sqrt(1.0 - zeta ** 2)
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        xs, _, offset = _run(k, c, dt, int(round(t_end / dt)))
        # e(t) = e0 exp(-zeta w0 t)(cos wd t + zeta w0 / wd sin wd t), e0 = -offset.
        exact = -offset * np.exp(-zeta * omega0 * t_end) * (np.cos(omega_d * t_end)
                                                              + zeta * omega0 / omega_d * np.sin(omega_d * t_end))
        errors.append(np.abs(xs[-1, 0] - offset - exact).max())
    assert errors[0] < 0.2 * np.abs(offset).max()
    assert errors[1] / errors[2] == pytest.approx(2.0, rel=0.2)  # first order in dt


def test_stiff_springs_stay_finite_and_land_on_target(taichi_f64):
    xs, vs, offset = _run(1e12, 0.0, 1e-3, 5)
    assert np.isfinite(xs).all() and np.isfinite(vs).all()
    np.testing.assert_allclose(xs[-1], np.broadcast_to(offset, xs[-1].shape), rtol=1e-9, atol=1e-9 * 0.1)


def test_set_targets_rejects_bad_gains(taichi_f64):
    _, model, _ = _single_tet_body()
    control = model.control()
    with pytest.raises(ValueError, match="stiffness"):
        control.set_targets(stiffness=-1.0)
    with pytest.raises(ValueError, match="positions"):
        control.set_targets(positions=np.zeros((3, 3)))


def test_split_target_pass_equals_the_fused_step(taichi_f64):
    """step(targets=False) then apply_targets is bitwise the same as one step with its springs."""
    from fem.generators import box_tet_mesh
    from fem.materials import Corotated
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mesh = box_tet_mesh((2, 1, 1), size=(0.2, 0.1, 0.1))
    builder = ModelBuilder()
    builder.add_body(mesh, Corotated(youngs_modulus=1e4, poisson_ratio=0.3), damping=0.01)
    model = builder.finalize()
    solver = Solver(model)
    control = model.control()
    goal = mesh.vertices + [0.0, 0.05, 0.0]
    control.set_targets(positions=goal, velocities=np.zeros_like(goal), stiffness=400.0, damping=20.0)
    fused, split = model.state(), model.state()
    for _ in range(3):
        solver.step(fused, fused, control, 1e-3)
        solver.step(split, split, control, 1e-3, targets=False)
        solver.apply_targets(split, control, 1e-3)
    assert np.array_equal(fused.positions(), split.positions())
    assert np.array_equal(fused.velocities(), split.velocities())
    assert not np.array_equal(fused.positions(), model.state().positions())


def test_targets_set_together_or_apart_and_a_bad_one_changes_nothing(taichi_f64):
    """Positions and velocities given together go up in one launch (the crowd's every substep): the fields must
    hold each one where it belongs, as when given one at a time; a bad value in either is refused before
    anything is written."""
    mesh, model, _ = _single_tet_body()
    rng = np.random.default_rng(7)
    goal, speed = rng.standard_normal((2, model.vertex_count, 3))
    together, apart = model.control(), model.control()
    together.set_targets(positions=goal, velocities=speed)
    apart.set_targets(positions=goal)
    apart.set_targets(velocities=speed)
    for control in (together, apart):
        np.testing.assert_array_equal(control.vertex_target_position.to_numpy(), goal)
        np.testing.assert_array_equal(control.vertex_target_velocity.to_numpy(), speed)
    bad = speed.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="velocities"):
        together.set_targets(positions=goal + 1.0, velocities=bad)
    np.testing.assert_array_equal(together.vertex_target_position.to_numpy(), goal)


def test_positions_and_velocities_in_one_download(taichi_f64):
    mesh, model, _ = _single_tet_body()
    state = model.state()
    rng = np.random.default_rng(8)
    x, v = rng.standard_normal((2, model.vertex_count, 3))
    state.set(positions=x, velocities=v)
    both = state.positions_and_velocities()
    np.testing.assert_array_equal(both[0], x)
    np.testing.assert_array_equal(both[1], v)
    copy = model.state()
    copy.copy_from(state)
    np.testing.assert_array_equal(copy.positions(), x)
    np.testing.assert_array_equal(copy.velocities(), v)
