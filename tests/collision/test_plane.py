"""The ground plane against closed forms: static sag under self-weight without sinking, Coulomb sliding
distance v0^2 / (2 mu g) (alone, and in an arena that re-solves every substep), frictionless sliding at
constant speed, and no penetration in a drop."""

import numpy as np
import pytest

from collision import ColliderPlane
from fem.generators import box_tet_mesh
from fem.materials import Corotated

G = 9.81


def _block(material, cells=(2, 6, 2), size=(0.2, 0.6, 0.2), damping=0.0, origin=(0.0, 0.0, 0.0)):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mesh = box_tet_mesh(cells, size, origin=origin)
    builder = ModelBuilder()
    builder.add_body(mesh, material, damping=damping)
    model = builder.finalize()
    return mesh, model, Solver(model, gravity=(0.0, -G, 0.0))


def test_resting_column_sags_by_self_weight_and_does_not_sink(taichi_f64):
    """A column of height H on the floor (nu = 0): top settles by rho g H^2 / (2 E), bottom stays at 0."""
    material = Corotated(youngs_modulus=2e4, poisson_ratio=0.0, density=1000.0)
    mesh, model, solver = _block(material, cells=(2, 8, 2), size=(0.2, 0.4, 0.2), damping=0.1)
    floor = ColliderPlane(friction=1.0)
    state, control = model.state(), model.control()
    for _ in range(72):  # 3 s at 24 fps: settles (damping ratio ~0.9 on the first axial mode)
        solver.advance(state, control, 1.0 / 24.0, colliders=[floor])
    x = state.positions()
    bottom = np.isclose(mesh.vertices[:, 1], 0.0)
    top = np.isclose(mesh.vertices[:, 1], 0.4)
    assert np.abs(x[bottom, 1]).max() < 1e-12, "bottom vertices sank into or left the floor"
    sag = 0.4 - x[top, 1].mean()
    expected = material.density * G * 0.4 ** 2 / (2 * material.youngs_modulus)
    assert sag == pytest.approx(expected, rel=0.02)
    assert np.abs(state.velocities()).max() < 1e-4 * np.sqrt(G * 0.4), "resting contact jitters"


@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_sliding_block_stops_after_coulomb_distance(taichi_f64, mu):
    material = Corotated(youngs_modulus=1e6, poisson_ratio=0.3, density=500.0)
    mesh, model, solver = _block(material, cells=(2, 1, 2), size=(0.2, 0.1, 0.2), damping=0.001)
    floor = ColliderPlane(friction=mu)
    state, control = model.state(), model.control()
    v0 = 1.0
    state.set(velocities=np.tile([v0, 0.0, 0.0], (mesh.vertex_count, 1)))
    stop_time = v0 / (mu * G)
    for _ in range(int(np.ceil(1.5 * stop_time * 24))):
        solver.advance(state, control, 1.0 / 24.0, colliders=[floor])
    distance = state.positions()[:, 0].mean() - mesh.vertices[:, 0].mean()
    assert distance == pytest.approx(v0 ** 2 / (2 * mu * G), rel=0.02)
    assert np.abs(state.velocities()[:, 0]).max() < 1e-3, "the block did not come to rest"


def test_sliding_block_stops_after_coulomb_distance_while_the_arena_re_solves(taichi_f64):
    """The same slide beside a resting block whose contacts stick afresh every substep (its stuck memory
    cleared before each step), so the arena runs a friction re-solve in every substep: the sliding block's
    friction must not depend on that (before the fix it went 1.88 times the Coulomb distance at 1 m/s)."""
    from fem.model import ModelBuilder
    from fem.solver import Solver

    mu = 0.5
    material = Corotated(youngs_modulus=1e6, poisson_ratio=0.3, density=500.0)
    slider = box_tet_mesh((2, 1, 2), (0.2, 0.1, 0.2))
    builder = ModelBuilder()
    builder.add_body(slider, material, damping=0.001)
    builder.add_body(box_tet_mesh((2, 1, 2), (0.2, 0.1, 0.2), origin=(3.0, 0.0, 0.0)), material, damping=0.001)
    model = builder.finalize()
    solver = Solver(model, gravity=(0.0, -G, 0.0))
    floor = ColliderPlane(friction=mu)
    state, control = model.state(), model.control()
    v0 = 0.5  # half the speed of the test above: a quarter of the distance in half the substeps
    v = np.zeros((model.vertex_count, 3))
    v[:slider.vertex_count, 0] = v0
    state.set(velocities=v)
    dt = solver.stable_dt(state, control)
    steps = int(np.ceil(1.5 * v0 / (mu * G) / dt))
    resolves = 0
    for _ in range(steps):
        solver.reset_damping_shares()  # the resting block's contacts stick afresh: a re-solve every substep
        solver.step(state, state, control, dt, colliders=[floor])
        resolves += solver.last_position_resolves
    assert resolves == steps, "the arena re-solved in every substep"
    x = state.positions()[:slider.vertex_count]
    distance = x[:, 0].mean() - slider.vertices[:, 0].mean()
    assert distance == pytest.approx(v0 ** 2 / (2 * mu * G), rel=0.02)
    assert np.abs(state.velocities()[:slider.vertex_count, 0]).max() < 1e-3, "the block did not come to rest"


def test_frictionless_block_keeps_sliding(taichi_f64):
    material = Corotated(youngs_modulus=1e6, poisson_ratio=0.3, density=500.0)
    mesh, model, solver = _block(material, cells=(2, 1, 2), size=(0.2, 0.1, 0.2), damping=0.001)
    floor = ColliderPlane(friction=0.0)
    state, control = model.state(), model.control()
    state.set(velocities=np.tile([0.7, 0.0, -0.2], (mesh.vertex_count, 1)))
    for _ in range(12):
        solver.advance(state, control, 1.0 / 24.0, colliders=[floor])
    m = model.host_mass
    momentum = (m[:, None] * state.velocities()).sum(axis=0)
    np.testing.assert_allclose(momentum[[0, 2]], m.sum() * np.array([0.7, -0.2]), rtol=1e-9)


def test_dropped_soft_block_never_penetrates(taichi_f64):
    material = Corotated(youngs_modulus=5e3, poisson_ratio=0.3, density=1000.0)
    mesh, model, solver = _block(material, cells=(3, 3, 3), size=(0.3, 0.3, 0.3), damping=0.01,
                                 origin=(0.0, 0.2, 0.0))
    floor = ColliderPlane(friction=0.5, thickness=0.0)
    state, control = model.state(), model.control()
    state.set(velocities=np.tile([0.0, -2.0, 0.0], (mesh.vertex_count, 1)))
    lowest = np.inf
    touched = False
    for _ in range(24):
        solver.advance(state, control, 1.0 / 48.0, colliders=[floor])
        y = state.positions()[:, 1]
        lowest = min(lowest, y.min())
        touched |= floor.contact_count > 0
    assert touched
    assert lowest > -1e-12


def test_plane_rejects_bad_parameters():
    with pytest.raises(ValueError, match="normal"):
        ColliderPlane(normal=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="friction"):
        ColliderPlane(friction=-0.1)
    with pytest.raises(ValueError, match="thickness"):
        ColliderPlane(thickness=float("nan"))
    with pytest.raises(ValueError, match="point"):
        ColliderPlane(point=(0.0, 1.0))
