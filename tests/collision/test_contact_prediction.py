"""Contacts predicted from the explicit kick (docs/decisions.md, "contacts predicted from the kick"): a contact
the kick predicts is held from the first position solve, one it misses is found on the solution and solved
again; a predicted contact that pulls is released (the step is then the step without the floor), unless its
constraint is pushing the vertex out of the floor."""

import numpy as np
import pytest

from collision import ColliderPlane
from fem.generators import box_tet_mesh
from fem.materials import Corotated

G = 9.81


def _block(damping, cells=(2, 2, 2), size=(0.2, 0.2, 0.2), origin=(0.0, 0.0, 0.0), youngs_modulus=2e4,
           **solver_options):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mesh = box_tet_mesh(cells, size, origin=origin)
    builder = ModelBuilder()
    builder.add_body(mesh, Corotated(youngs_modulus=youngs_modulus, poisson_ratio=0.3, density=1000.0),
                     damping=damping)
    model = builder.finalize()
    return mesh, model, Solver(model, gravity=(0.0, -G, 0.0), **solver_options)


def test_a_resting_block_holds_its_contacts_from_the_first_solve(taichi_f64):
    """Settled on the floor, every substep's contacts are the ones the kick predicted, all held as sticking
    from the first solve and all inside the friction cone after it (docs/decisions.md, "sticking
    predicted"): the position solve runs once, and the bottom stays on the floor."""
    mesh, model, solver = _block(damping=0.1)
    floor = ColliderPlane(friction=1.0)
    state, control = model.state(), model.control()
    for _ in range(24):  # 1 s: lands (it starts on the floor) and settles
        solver.advance(state, control, 1.0 / 24.0, colliders=[floor])
    missed, resolves = 0, 0
    bottom = np.isclose(mesh.vertices[:, 1], 0.0)
    dt = 1.0 / 240.0
    for _ in range(48):
        floor.set_time(0.0)
        solver.step(state, state, control, dt, colliders=[floor])
        missed += solver.last_missed_contacts
        resolves += solver.last_position_resolves
        assert solver.contact_count == floor.contact_count == solver.last_held_contacts == bottom.sum()
        np.testing.assert_array_equal(solver.stuck_contacts(), bottom)
    assert missed == 0
    assert resolves == 0, "held contacts that stay in the friction cone need no friction re-solve"
    assert np.abs(state.positions()[bottom, 1]).max() < 1e-12, "the bottom sank into or left the floor"


def _falling_block_with_a_rising_corner(cg_tolerance):
    """A block 2 mm above the floor falling at 1 m/s, one bottom corner rising at 1 m/s relative to it, and
    damped hard: the explicit kick keeps that corner off the floor over a 1/240 s substep,
    while the damped solution, which takes most of its relative velocity away, brings it down (4 mm)."""
    mesh, model, solver = _block(damping=1.0, origin=(0.0, 0.002, 0.0), cg_tolerance=cg_tolerance)
    state, control = model.state(), model.control()
    v = np.tile([0.0, -1.0, 0.0], (mesh.vertex_count, 1))
    bottom = np.flatnonzero(np.isclose(mesh.vertices[:, 1], 0.002))
    corner = bottom[np.argmin(mesh.vertices[bottom, 0] + mesh.vertices[bottom, 2])]
    v[corner, 1] = 0.0
    state.set(velocities=v)
    return model, solver, state, control, bottom, corner


def test_a_contact_the_guess_misses_is_found_on_the_solution(taichi_f64):
    """The rising corner is missed by the guess and found on the solution: the position solve runs once more
    (then again for friction), and the corner ends the step on the floor like the rest of the bottom (a
    plane contact removes the whole gap at x: exactly 0 m), none below it."""
    dt = 1.0 / 240.0
    model, solver, state, control, bottom, corner = _falling_block_with_a_rising_corner(1e-10)
    floor = ColliderPlane(friction=0.5)
    solver.step(state, state, control, dt, colliders=[floor])
    assert solver.last_missed_contacts == 1
    assert solver.contact_count == floor.contact_count == len(bottom)
    assert solver.last_position_resolves == 2
    y = state.positions()[:, 1]
    assert np.abs(y[bottom]).max() < 1e-12
    assert y.min() >= -1e-12


def test_the_missed_corner_is_a_real_miss(taichi_f64):
    """Without the floor, the solved step takes the rising corner below it, while the explicit kick keeps it
    2 mm minus g dt^2 / 2 above: a contact only the solution finds."""
    dt = 1.0 / 240.0
    model, solver, state, control, bottom, corner = _falling_block_with_a_rising_corner(1e-10)
    y0 = state.positions()[corner, 1]
    kicked = y0 + dt * (0.0 - 0.5 * dt * G)  # the kick at the rest shape: no elastic force, gravity only
    solver.step(state, state, control, dt)
    assert kicked > 1e-3
    assert state.positions()[corner, 1] < -1e-4


def test_a_predicted_contact_that_pulls_is_released(taichi_f64):
    """A block on the floor rising at 1 m/s with its bottom layer falling at 1 m/s relative to it, damped
    hard: the kick predicts the bottom into the floor, but the damped solution lifts it (the body drags it
    up), so each contact's impulse pulls. Released, the step is the step without the floor (to the solves'
    accuracy), and nothing is left in contact."""
    dt = 1.0 / 240.0
    results = []
    for with_floor in (True, False):
        mesh, model, solver = _block(damping=1.0, cg_tolerance=1e-10)
        state, control = model.state(), model.control()
        v = np.tile([0.0, 1.0, 0.0], (mesh.vertex_count, 1))
        bottom = np.isclose(mesh.vertices[:, 1], 0.0)
        v[bottom, 1] = -1.0
        state.set(velocities=v)
        floor = ColliderPlane(friction=0.5)
        solver.step(state, state, control, dt, colliders=[floor] if with_floor else [])
        results.append(state.positions())
        if with_floor:
            assert floor.contact_count == bottom.sum(), "the kick predicts every bottom vertex into the floor"
            assert solver.contact_count == 0 and solver.last_missed_contacts == 0
            assert solver.last_position_resolves == 1
    released, free = results
    assert free[bottom, 1].min() > 1e-4, "the damped step lifts the bottom"
    np.testing.assert_allclose(released, free, rtol=0.0, atol=1e-9)


def test_a_contact_pushed_out_of_the_floor_is_kept_though_its_neighbours_drag_it(taichi_f64):
    """A block sunk 10 mm into the floor but for one bottom corner sunk 1 mm, damped hard: the push-out moves
    the deep vertices 10 mm in the step and drags the shallow corner faster than its own 1 mm, so its impulse
    pulls; a pushed-out contact is kept anyway, so the corner lands on the floor at rest in the normal
    direction like the rest of the bottom (released, it would keep the drag as velocity)."""
    dt = 1.0 / 240.0
    mesh, model, solver = _block(damping=1.0, origin=(0.0, -0.01, 0.0), cg_tolerance=1e-10)
    state, control = model.state(), model.control()
    x = mesh.vertices.copy()
    bottom = np.flatnonzero(np.isclose(x[:, 1], -0.01))
    corner = bottom[np.argmin(x[bottom, 0] + x[bottom, 2])]
    x[corner, 1] = -0.001
    state.set(positions=x)
    floor = ColliderPlane(friction=0.0)
    solver.step(state, state, control, dt, colliders=[floor])
    assert solver.contact_count == floor.contact_count == len(bottom)
    y, vy = state.positions()[:, 1], state.velocities()[:, 1]
    assert np.abs(y[bottom]).max() < 1e-12, "the bottom, the corner included, lands on the floor"
    assert np.abs(vy[bottom]).max() < 1e-12, "and its normal velocity is the floor's"


def _settled_block(mu, cg_tolerance=1e-4, youngs_modulus=2e4):
    """A 0.2 m block settled on a floor of friction ``mu`` for 1 s: its bottom vertices stick."""
    mesh, model, solver = _block(damping=0.1, cg_tolerance=cg_tolerance, youngs_modulus=youngs_modulus)
    floor = ColliderPlane(friction=mu)
    state, control = model.state(), model.control()
    for _ in range(24):
        solver.advance(state, control, 1.0 / 24.0, colliders=[floor])
    bottom = np.isclose(mesh.vertices[:, 1], 0.0)
    np.testing.assert_array_equal(solver.stuck_contacts(), bottom)
    return mesh, model, solver, floor, state, control, bottom


def test_held_contacts_inside_the_friction_cone_stay(taichi_f64):
    """Pushed sideways at a fifth of the friction limit (a body acceleration 0.2 mu g), the settled block
    stays: its bottom creeps less than 1/150 of what it would slide on ice in the 0.25 s (a few contacts at
    the edges, whose share of the push exceeds mu times their load in the first shear swing, slip and stick
    again), and once the swing is damped every contact is held inside the cone, no substep solving twice."""
    mu = 0.5
    mesh, model, solver, floor, state, control, bottom = _settled_block(mu)
    push = 0.2 * mu * G
    control.set_body_accelerations([0], [[push, 0.0, 0.0]])
    start = state.positions()[bottom]
    steps, dt = 60, 1.0 / 240.0
    for k in range(steps):
        floor.set_time(0.0)
        solver.step(state, state, control, dt, colliders=[floor])
        if k >= steps - 20:
            assert solver.last_held_contacts == bottom.sum() and solver.last_position_resolves == 0
            np.testing.assert_array_equal(solver.stuck_contacts(), bottom)
    x = state.positions()
    on_ice = 0.5 * push * (steps * dt) ** 2
    assert np.abs(x[bottom] - start).max() < on_ice / 150.0
    assert x[:, 0].max() - mesh.vertices[:, 0].max() > 1e-4, "the push shears the block above its bottom"


def test_held_contacts_pushed_out_of_the_friction_cone_slide_at_coulomb_acceleration(taichi_f64):
    """Pushed sideways at 1.5 times the friction limit, the held contacts leave the cone in the first
    substep (the solve runs again with them sliding) and the block slides with a - mu g."""
    mu = 0.5
    mesh, model, solver, floor, state, control, bottom = _settled_block(mu)
    push = 1.5 * mu * G
    control.set_body_accelerations([0], [[push, 0.0, 0.0]])
    floor.set_time(0.0)
    solver.step(state, state, control, 1.0 / 240.0, colliders=[floor])
    assert solver.last_held_contacts == bottom.sum()
    assert solver.last_position_resolves == 1
    memory = solver.stuck_contacts()
    assert (memory == 1).sum() < bottom.sum(), "held contacts left the cone"
    assert (memory[bottom] != 0).all(), "those that left it slip on, not held again in the next substep"
    mass = model.host_mass
    times, along = [], []
    t = 1.0 / 240.0
    for _ in range(36):
        solver.advance(state, control, 1.0 / 60.0, colliders=[floor])
        t += 1.0 / 60.0
        times.append(t)
        along.append(mass @ state.positions()[:, 0] / mass.sum())
    times, along = np.array(times), np.array(along)
    window = times > 0.1
    a = 2.0 * np.polyfit(times[window], along[window], 2)[0]
    assert a == pytest.approx(push - mu * G, rel=0.05)


def test_a_held_contact_that_pulls_is_released(taichi_f64):
    """The settled block lifted by a body acceleration of 5 g: the contacts the kick still finds are held
    (a third of the bottom: the compressed bottom layer's elastic push keeps their kick downward), but would
    have to pull the block down, so they are released and the step is the step without the floor (to the
    solves' accuracy)."""
    mu = 0.5
    results = []
    for with_floor in (True, False):
        mesh, model, solver, floor, state, control, bottom = _settled_block(mu, cg_tolerance=1e-10)
        control.set_body_accelerations([0], [[0.0, 5.0 * G, 0.0]])
        floor.set_time(0.0)
        solver.step(state, state, control, 1.0 / 240.0, colliders=[floor] if with_floor else [])
        if with_floor:
            assert solver.last_held_contacts >= bottom.sum() // 3
            assert solver.contact_count == 0 and not solver.stuck_contacts().any()
        results.append(state.positions())
    released, free = results
    assert free[bottom, 1].min() > 1e-6, "the step lifts the bottom"
    np.testing.assert_allclose(released, free, rtol=0.0, atol=1e-9)


def test_restoring_the_stuck_contacts_repeats_the_uninterrupted_runs_bits(taichi_f64):
    """The contacts predicted to stick are part of what a re-sim restores: a solver given the saved state,
    damping shares and stuck contacts repeats the run bit for bit; given the shares alone (every contact
    found afresh, as from a checkpoint written before the prediction) it does not."""
    mesh, model, solver, floor, state, control, bottom = _settled_block(0.5)
    control.set_body_accelerations([0], [[0.3 * G, 0.0, 0.0]])  # some contacts slip, some stick
    saved = state.positions(), state.velocities(), solver.damping_shares(), solver.stuck_contacts()
    for _ in range(12):
        solver.advance(state, control, 1.0 / 60.0, colliders=[floor])
    for stuck in (saved[3], None):
        resumed_mesh, resumed_model, resumed_solver = _block(damping=0.1)
        resumed, resumed_control = resumed_model.state(), resumed_model.control()
        resumed.set(positions=saved[0], velocities=saved[1])
        resumed_solver.set_damping_shares(resumed, saved[2], stuck_contacts=stuck)
        resumed_control.set_body_accelerations([0], [[0.3 * G, 0.0, 0.0]])
        resumed_floor = ColliderPlane(friction=0.5)
        for _ in range(12):
            resumed_solver.advance(resumed, resumed_control, 1.0 / 60.0, colliders=[resumed_floor])
        assert np.array_equal(resumed.positions(), state.positions()) == (stuck is not None)


def test_stuck_contacts_of_the_wrong_shape_are_refused(taichi_f64):
    mesh, model, solver = _block(damping=0.1)
    shares = np.zeros((2, model.vertex_count, 3))
    with pytest.raises(ValueError, match=r"stuck_contacts: expected 27 values of 0, 1 or 2"):
        solver.set_damping_shares(model.state(), shares, stuck_contacts=np.zeros(26, bool))
    with pytest.raises(ValueError, match=r"stuck_contacts: expected 27 values of 0, 1 or 2"):
        solver.set_damping_shares(model.state(), shares, stuck_contacts=np.full(27, 3))
