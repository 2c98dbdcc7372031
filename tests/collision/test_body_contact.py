"""Two soft bodies thrown at each other: no interpenetration beyond the tolerance, linear and angular momentum
conserved, and two runs bitwise equal."""

import numpy as np
import pytest

pytest.importorskip("fcl")

import collision  # noqa: E402
from fem.generators import implicit_tet_mesh  # noqa: E402
from fem.materials import Corotated  # noqa: E402

RADIUS = 0.1


@pytest.fixture(scope="module")
def pair(taichi_f64):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mesh = implicit_tet_mesh(lambda p: np.linalg.norm(p, axis=1) < RADIUS, (-0.1, -0.1, -0.1), (0.1, 0.1, 0.1),
                             0.04, name="ball")
    builder = ModelBuilder()
    material = Corotated(youngs_modulus=2e4, poisson_ratio=0.3, density=1000.0)
    # off-centre (y offset) so the impact spins them: a non-trivial angular momentum
    builder.add_body(mesh, material, damping=0.01, name="a", positions=mesh.vertices + [-0.13, 0.04, 0.0])
    builder.add_body(mesh, material, damping=0.01, name="b", positions=mesh.vertices + [0.13, -0.04, 0.01])
    model = builder.finalize()
    # one contact object for all runs: each new one compiles its kernels again (~8 s here)
    return mesh, model, Solver(model, gravity=(0.0, 0.0, 0.0)), collision.BodyContact(model, friction=0.4)


def _start(model):
    state, control = model.state(), model.control()
    v = np.zeros((model.vertex_count, 3))
    v[model.body_slice(0)] = [1.5, 0.0, 0.0]
    v[model.body_slice(1)] = [-1.0, 0.1, 0.0]
    state.set(velocities=v)
    return state, control


def _angular(model, state):
    return (model.host_mass[:, None] * np.cross(state.positions(), state.velocities())).sum(0)


def test_thrown_bodies_bounce_without_interpenetrating_and_conserve_momentum(pair):
    mesh, model, solver, contact = pair
    state, control = _start(model)
    m = model.host_mass
    p0 = m @ state.velocities()
    scale = np.linalg.norm((m[:, None] * np.abs(state.velocities())).sum(0))
    l0 = _angular(model, state)
    dt = 1.0 / 48 / 12
    deepest, contacts, contact_spin = 0.0, 0, np.zeros(3)
    for _ in range(12 * 12):  # 0.25 s
        solver.step(state, state, control, dt)
        before = _angular(model, state)
        contact.resolve(state, dt)
        contact_spin += _angular(model, state) - before
        deepest = max(deepest, contact.max_depth)
        contacts += contact.contact_count
    assert contacts > 0
    # penetration found before each push-out stays below a tenth of the lattice spacing (0.04 m)
    assert deepest < 0.004, f"deepest penetration {deepest} m"
    np.testing.assert_allclose(m @ state.velocities(), p0, rtol=0, atol=1e-9 * scale)
    # the contact impulses change the angular momentum by round-off only, and so does the step
    assert np.linalg.norm(contact_spin) < 1e-12 * np.linalg.norm(l0)
    assert np.linalg.norm(_angular(model, state) - l0) < 1e-6 * np.linalg.norm(l0)
    # they bounced: body a now moves slower than thrown along +x
    va = m[model.body_slice(0)] @ state.velocities()[model.body_slice(0)] / m[model.body_slice(0)].sum()
    assert va[0] < 0.5
    # no surface vertex is left inside the other body at the end
    x = state.positions()
    from collision.shapes import winding_numbers
    surface = mesh.boundary_faces
    for a, b in ((0, 1), (1, 0)):
        inside = winding_numbers(x[model.body_slice(a)][np.unique(surface)], x[model.body_slice(b)], surface)
        assert (inside < 0.5).all()


def _throw(model, solver, contact, frames):
    state, control = _start(model)
    t = 0.0
    for _ in range(frames):
        collision.advance(solver, state, control, 1.0 / 48, time=t, contact=contact)
        t += 1.0 / 48
    return state


def test_two_runs_are_bitwise_equal(pair):
    _, model, solver, contact = pair
    first = _throw(model, solver, contact, 6)
    second = _throw(model, solver, contact, 6)
    assert np.array_equal(first.positions(), second.positions())
    assert np.array_equal(first.velocities(), second.velocities())
