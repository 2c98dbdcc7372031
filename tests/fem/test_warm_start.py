"""The damping solves' warm start (fem.solver, fem.solver_kernels._cg_start) against independent references.

- over the same steps of a smooth motion, warm-started solves take fewer CG iterations than cold ones (each
  step's shares reset) and land at least as near a tightly converged reference (cg_tolerance 1e-12);
- a warm start depends only on the trajectory: a step from a State set since, or from another State, gives
  a fresh solver's bits;
- the shares restored with the state (what a checkpoint keeps) repeat an uninterrupted run's bits, and the
  state alone does not;
- the momenta with CG stopped after one or two iterations, warm-started from the second step on:
  tests/fem/test_preconditioner.py.
"""

import numpy as np
import pytest

from fem.generators import box_tet_mesh
from fem.materials import HardeningCorotated
from fem.mesh import TetMesh

STEPS = 30


def _setup(**solver_kwargs):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    rng = np.random.default_rng(8)
    mesh = box_tet_mesh((3, 2, 2), (0.3, 0.2, 0.2))
    x = mesh.vertices.copy()
    interior = np.setdiff1d(np.arange(mesh.vertex_count), mesh.boundary_vertices)
    x[interior] += 0.015 * rng.uniform(-1, 1, (interior.size, 3))
    builder = ModelBuilder()
    builder.add_body(TetMesh(x, mesh.tets, name="jelly"),
                     HardeningCorotated(youngs_modulus=2e4, poisson_ratio=0.3, density=1000.0), damping=0.05,
                     damping_model="green")
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, 0.0, 0.0), **solver_kwargs)
    x0 = model.host_rest_positions + 0.01 * rng.standard_normal((model.vertex_count, 3))
    # A spin and a smooth stretch, the kind of motion a character's deformation is: its damping changes little
    # from one substep to the next (the warm start's premise). Noise velocities, damped out within a few
    # substeps, would not be.
    rho = x0 - x0.mean(axis=0)
    stretch = np.array([[2.0, 0.5, 0.0], [0.5, -1.0, 0.3], [0.0, 0.3, -1.0]])
    v0 = np.cross([1.0, 3.0, -2.0], rho) + rho @ stretch.T
    return model, solver, x0, v0


def _run(model, solver, state, control, steps, *, cold=False):
    """Steps ``state`` in place; returns the CG iterations taken."""
    iterations = 0
    for _ in range(steps):
        if cold:
            solver.reset_damping_shares()
        solver.step(state, state, control, 0.5 * model.cfl_dt)
        iterations += sum(solver.last_cg_iterations)
    return iterations


def test_warm_starts_take_fewer_iterations_and_land_where_cold_ones_do(taichi_f64):
    results = {}
    for label, cold, tolerance in (("warm", False, 1e-4), ("cold", True, 1e-4), ("reference", True, 1e-12)):
        model, solver, x0, v0 = _setup(cg_tolerance=tolerance)
        state, control = model.state(), model.control()
        state.set(positions=x0, velocities=v0)
        iterations = _run(model, solver, state, control, STEPS, cold=cold)
        results[label] = (iterations, state.positions(), state.velocities())
    (warm_it, x_warm, v_warm), (cold_it, x_cold, v_cold), (_, x_ref, v_ref) = (
        results["warm"], results["cold"], results["reference"])
    assert np.abs(x_ref - x0).max() > 1e-3  # it moved and deformed
    # Measured: 381 against 431 iterations, positions 1.5e-6 against 7.0e-6 m from the reference. The warm
    # threshold is the guess's damping impulse, nearer the solution's than the kick's (smaller, since damping
    # takes velocity out), so warm solves also stop nearer the solution.
    assert warm_it < cold_it, (warm_it, cold_it)
    cold_error = np.abs(x_cold - x_ref).max()
    assert cold_error > 0.0  # the tolerance leaves an error to compare against
    assert np.abs(x_warm - x_ref).max() <= cold_error
    assert np.abs(v_warm - v_ref).max() <= np.abs(v_cold - v_ref).max()


def test_a_step_from_a_state_set_since_or_from_another_state_starts_cold(taichi_f64):
    model, solver, x0, v0 = _setup()
    control = model.control()
    state = model.state()
    state.set(positions=x0, velocities=v0)
    _run(model, solver, state, control, 10)
    assert np.abs(solver.damping_shares()).max() > 0.0
    state.set(positions=x0, velocities=v0)  # the same values, set again: another trajectory's start
    _run(model, solver, state, control, 5)
    other = model.state()
    other.set(positions=x0, velocities=v0)
    _run(model, solver, other, control, 5)
    fresh_model, fresh_solver, _, _ = _setup()
    fresh = fresh_model.state()
    fresh.set(positions=x0, velocities=v0)
    _run(fresh_model, fresh_solver, fresh, fresh_model.control(), 5)
    for stepped in (state, other):
        assert np.array_equal(stepped.positions(), fresh.positions())
        assert np.array_equal(stepped.velocities(), fresh.velocities())


def test_restored_shares_repeat_the_uninterrupted_runs_bits(taichi_f64):
    model, solver, x0, v0 = _setup()
    state, control = model.state(), model.control()
    state.set(positions=x0, velocities=v0)
    _run(model, solver, state, control, 6)
    saved = state.positions(), state.velocities(), solver.damping_shares(), solver.stuck_contacts()
    _run(model, solver, state, control, 6)
    for restore in (True, False):
        resumed_model, resumed_solver, _, _ = _setup()
        resumed = resumed_model.state()
        resumed.set(positions=saved[0], velocities=saved[1])
        if restore:
            resumed_solver.set_damping_shares(resumed, saved[2], stuck_contacts=saved[3])
        _run(resumed_model, resumed_solver, resumed, resumed_model.control(), 6)
        same = np.array_equal(resumed.positions(), state.positions())
        assert same == restore


def test_shares_of_the_wrong_shape_are_refused(taichi_f64):
    model, solver, _, _ = _setup()
    with pytest.raises(ValueError, match=r"expected finite values of shape \(2, 36, 3\)"):
        solver.set_damping_shares(model.state(), np.zeros((2, 35, 3)))
