"""Nodal volume projection (Irving, Schroeder, Fedkiw 2007) against its numpy twin and physical invariants.

- the kernel projection equals the float64 twin (fem.volume_reference) with pins, normal constraints, weights
  and several bodies, in both modes;
- the projected velocity satisfies J v = r on the constrained rows (divergence-free / volume-correcting);
- a free body keeps its linear and angular momentum; held vertices are not moved, sliding ones only
  tangentially; weight 0 and unselected bodies are untouched;
- the rest state is a fixed point (rest volumes reproduced, zero velocity stays zero);
- a stepped run is bitwise reproducible and a body steps bitwise the same alone or in the arena.
"""

import numpy as np
import pytest

from fem.generators import bcc_tet_mesh, box_tet_mesh
from fem.materials import Corotated, HardeningCorotated
from fem.mesh import TetMesh
from fem.volume_reference import diagonal_preconditioner, nodal_volumes, project_velocities, tet_volume_gradients

SOFT = HardeningCorotated(youngs_modulus=2e4, poisson_ratio=0.0, density=1000.0)


def _jelly(rng, cells=(3, 2, 2), size=(0.3, 0.2, 0.2), noise=0.15):
    mesh = box_tet_mesh(cells, size)
    x = mesh.vertices.copy()
    h = min(s / c for s, c in zip(size, cells))
    interior = np.setdiff1d(np.arange(mesh.vertex_count), mesh.boundary_vertices)
    x[interior] += noise * h * rng.uniform(-1, 1, (interior.size, 3))
    return TetMesh(x, mesh.tets, name="jelly")


def _build(meshes, material=SOFT, damping=0.0, **volume_kwargs):
    from fem.model import ModelBuilder
    from fem.volume import VolumeProjection

    builder = ModelBuilder()
    for i, mesh in enumerate(meshes):
        builder.add_body(mesh, material, name=f"b{i}", damping=damping)
    model = builder.finalize()
    return model, VolumeProjection(model, **volume_kwargs)


def _body_ranges(model):
    return [model.body_slice(i) for i in range(model.body_count)]


def _jacobian_rate(model, x, v):
    _, grad = tet_volume_gradients(x, model.host_tets)
    s = np.einsum("tak,tak->t", grad, v[model.host_tets])
    return 0.25 * np.bincount(model.host_tets.ravel(), weights=np.repeat(s, 4), minlength=model.vertex_count)


def _jacobian_transpose(model, grad, lam):
    s = 0.25 * lam[model.host_tets].sum(axis=1)
    return np.stack([np.bincount(model.host_tets.ravel(), weights=(s[:, None] * grad[:, :, k]).ravel(),
                                 minlength=model.vertex_count) for k in range(3)], axis=1)


@pytest.mark.parametrize("correct_volume", [False, True])
def test_projection_matches_numpy_twin(taichi_f64, correct_volume):
    from fem import contact_kernels as ck
    from fem.solver import VertexConstraints

    rng = np.random.default_rng(4)
    model, proj = _build([_jelly(rng), bcc_tet_mesh((2, 1, 1), 0.1)], tolerance=1e-12, max_iterations=400,
                         recovery_rate=5.0)
    n = model.vertex_count
    weight = np.where(rng.random(n) < 0.2, rng.uniform(0.0, 1.0, n), 1.0)
    proj.set_weights(vertex_weight=weight)
    state, control = model.state(), model.control()
    x = model.host_rest_positions + 0.02 * rng.standard_normal((n, 3))
    v = rng.standard_normal((n, 3))
    state.set(positions=x, velocities=v)
    pins = np.array([0, 7, model.bodies[1].vertex_start + 2])
    control.pin(pins)
    cons = VertexConstraints(n)
    ck.load_pins(model, control, cons)
    kind = cons.kind.to_numpy()
    sliding = np.array([3, 11, model.bodies[1].vertex_start + 5])
    normal = rng.standard_normal((sliding.size, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    kind[sliding] = 2
    all_normals = np.zeros((n, 3))
    all_normals[sliding] = normal
    cons.kind.from_numpy(kind)
    cons.normal.from_numpy(all_normals)
    dt = 1e-3
    iterations = proj.project(control, cons, state.x, state.v, dt, correct_volume=correct_volume)
    assert iterations > 2
    v_ti = state.velocities()
    v_ref, _ = project_velocities(x, v, tets=model.host_tets, mass=model.host_mass,
                                  rest_tet_volume=model.host_rest_volume, body_ranges=_body_ranges(model),
                                  vertex_weight=weight, dt=dt, correct_volume=correct_volume,
                                  recovery_rate=5.0, kind=kind, normal=all_normals, tolerance=1e-12,
                                  max_iterations=400)
    change = np.abs(v_ref - v).max()
    assert change > 0.1, "the projection changed nothing"
    np.testing.assert_allclose(v_ti, v_ref, rtol=0, atol=1e-9 * change, err_msg="projected velocities")
    # Held vertices keep their velocity, sliding ones change only tangentially.
    np.testing.assert_array_equal(v_ti[pins], v[pins])
    np.testing.assert_allclose(np.einsum("ij,ij->i", v_ti[sliding] - v[sliding], normal), 0.0, atol=1e-12)


@pytest.mark.parametrize("correct_volume", [False, True])
def test_projection_reaches_the_target_rates(taichi_f64, correct_volume):
    """Free vertices, weight 1: the system is consistent (though singular: Kuhn meshes have a few dependent
    nodal-volume rows), and afterwards J v = r, with r the bounded volume correction or 0."""
    rng = np.random.default_rng(11)
    model, proj = _build([_jelly(rng)], tolerance=1e-10, max_iterations=400, recovery_rate=5.0)
    n = model.vertex_count
    state, control = model.state(), model.control()
    x = model.host_rest_positions + 0.01 * rng.standard_normal((n, 3))
    v = rng.standard_normal((n, 3))
    state.set(positions=x, velocities=v)
    dt = 1e-3
    proj.project_state(state, control, dt, correct_volume=correct_volume)
    rate_new = _jacobian_rate(model, x, state.velocities())
    target = np.zeros(n)
    if correct_volume:
        volume = nodal_volumes(tet_volume_gradients(x, model.host_tets)[0], model.host_tets, n)
        rest = nodal_volumes(model.host_rest_volume, model.host_tets, n)
        target = np.clip(rest - volume, -rest * dt * 5.0, rest * dt * 5.0) / dt
        assert (np.abs(rest - volume) > rest * dt * 5.0).any(), "the recovery bound is not exercised"
    # The rows of J are dependent, so a volume correction can have a part no velocity reaches to first
    # order: CR then gives the least-squares solution in its preconditioner's norm, J^T P^-1 (J v - r) = 0.
    _, grad = tet_volume_gradients(x, model.host_tets)
    diag, _ = diagonal_preconditioner(grad, model.host_tets, model.host_mass, np.zeros(n, int), np.zeros((n, 3)))
    residual = rate_new - target
    optimality = _jacobian_transpose(model, grad, residual / diag)
    start = _jacobian_transpose(model, grad, (_jacobian_rate(model, x, v) - target) / diag)
    assert np.abs(optimality).max() < 1e-8 * np.abs(start).max()
    if not correct_volume:  # J v = 0 lies in the range of J
        np.testing.assert_allclose(rate_new, 0.0, atol=1e-8 * np.abs(_jacobian_rate(model, x, v)).max())


def test_projection_keeps_momentum_of_a_free_body(taichi_f64):
    rng = np.random.default_rng(5)
    model, proj = _build([_jelly(rng, (3, 3, 3), (0.3, 0.3, 0.3))], tolerance=1e-8)
    state, control = model.state(), model.control()
    x = model.host_rest_positions + 0.02 * rng.standard_normal((model.vertex_count, 3))
    v = rng.standard_normal((model.vertex_count, 3))
    state.set(positions=x, velocities=v)
    proj.project_state(state, control, 1e-3, correct_volume=True)
    v_new, m = state.velocities(), model.host_mass[:, None]
    assert np.abs(v_new - v).max() > 0.1
    scale = np.abs(m * v).sum()
    np.testing.assert_allclose((m * v_new).sum(axis=0), (m * v).sum(axis=0), rtol=0, atol=1e-13 * scale)
    angular = lambda w: np.cross(x, m * w).sum(axis=0)  # noqa: E731
    np.testing.assert_allclose(angular(v_new), angular(v), rtol=0, atol=1e-13 * scale)


def test_rest_state_is_a_fixed_point(taichi_f64):
    rng = np.random.default_rng(6)
    mesh = _jelly(rng)
    model, proj = _build([mesh])
    state, control = model.state(), model.control()
    volume, rest = proj.nodal_volumes(state, control)
    np.testing.assert_allclose(volume, rest, rtol=1e-14)
    np.testing.assert_allclose(rest.sum(), mesh.total_volume, rtol=1e-14)
    assert proj.project_state(state, control, 1e-3, correct_volume=True) == 0
    assert np.all(state.velocities() == 0.0)
    # A rigid motion keeps every nodal volume, so the projection leaves it alone.
    omega = np.array([0.3, -1.0, 2.0])
    v = np.cross(omega, mesh.vertices) + np.array([0.5, 0.0, -1.0])
    state.set(velocities=v)
    proj.project_state(state, control, 1e-3, correct_volume=False)
    np.testing.assert_allclose(state.velocities(), v, rtol=0, atol=1e-12)


def test_unselected_bodies_and_zero_weight_are_untouched(taichi_f64):
    rng = np.random.default_rng(7)
    model, proj = _build([_jelly(rng), _jelly(rng)], bodies=[1])
    state, control = model.state(), model.control()
    v = rng.standard_normal((model.vertex_count, 3))
    state.set(velocities=v)
    proj.project_state(state, control, 1e-3, correct_volume=False)
    b0, b1 = model.body_slice(0), model.body_slice(1)
    np.testing.assert_array_equal(state.velocities()[b0], v[b0])
    assert np.abs(state.velocities()[b1] - v[b1]).max() > 0.1
    proj.set_weights(vertex_weight=np.zeros(model.vertex_count))
    state.set(velocities=v)
    assert proj.project_state(state, control, 1e-3, correct_volume=False) == 0
    np.testing.assert_array_equal(state.velocities(), v)
    with pytest.raises(ValueError, match="vertex_weight"):
        proj.set_weights(vertex_weight=np.full(model.vertex_count, 1.5))
    with pytest.raises(ValueError, match="bodies"):
        proj.set_weights(bodies=[2])
    from fem.solver import Solver

    other, _ = _build([_jelly(rng)])
    with pytest.raises(ValueError, match="VolumeProjection"):
        Solver(other, volume=proj)


def _scene(rng):
    """Two bodies with per-body (local) initial state, pins, target springs, painted weights and stretch."""
    meshes = [_jelly(rng), bcc_tet_mesh((2, 1, 1), 0.1)]
    bodies = []
    for mesh in meshes:
        n, t = mesh.vertex_count, mesh.tet_count
        springs = np.zeros(n, bool)
        springs[rng.choice(n, 2, replace=False)] = True
        stretch = np.broadcast_to(np.eye(3), (t, 3, 3)) * (1.0 + rng.uniform(-0.05, 0.05, (t, 1, 1)))
        bodies.append(dict(
            mesh=mesh, x=mesh.vertices * np.array([1.1, 0.8, 1.05]) + 0.003 * rng.standard_normal((n, 3)),
            v=0.3 * rng.standard_normal((n, 3)), pins=np.array([1]),
            weight=np.where(rng.random(n) < 0.3, rng.uniform(0.0, 1.0, n), 1.0),
            stiffness=np.where(springs, 1e4, 0.0), damping=np.where(springs, 5.0, 0.0), stretch=stretch))
    return bodies


def _build_scene(bodies):
    """Model, solver (with projection) and a function that sets the initial state and controls."""
    from fem.model import ModelBuilder
    from fem.solver import Solver
    from fem.volume import VolumeProjection

    builder = ModelBuilder()
    for i, b in enumerate(bodies):
        builder.add_body(b["mesh"], SOFT, name=f"b{i}", damping=0.01, damping_model="green", positions=b["x"])
    model = builder.finalize()
    cat = lambda key: np.concatenate([b[key] for b in bodies])  # noqa: E731
    proj = VolumeProjection(model, vertex_weight=cat("weight"), tolerance=1e-12, max_iterations=60,
                            recovery_rate=20.0)
    solver = Solver(model, volume=proj, cg_tolerance=1e-13, cg_max_iterations=500)
    pins = np.concatenate([model.bodies[i].vertex_start + b["pins"] for i, b in enumerate(bodies)])

    def start():
        state, control = model.state(), model.control()
        state.set(velocities=cat("v"))
        control.pin(pins, velocity=(0.0, -0.2, 0.0))
        control.set_targets(positions=np.concatenate([b["mesh"].vertices for b in bodies]),
                            velocities=np.zeros((model.vertex_count, 3)), stiffness=cat("stiffness"),
                            damping=cat("damping"))
        control.set_rest_stretch_inverse(cat("stretch"))
        return state, control

    return model, proj, solver, pins, start


@pytest.mark.slow
def test_steps_match_the_twin_and_are_bitwise_reproducible_alone_or_in_the_arena(taichi_f64):
    """Several Newmark substeps with the projection, pins, target springs, painted weights and a rest-state
    stretch: Taichi against fem.reference (which calls fem.volume_reference); two runs bitwise equal; body 1
    alone bitwise equal to body 1 in the arena."""
    from fem.reference import ReferenceArena, ReferenceBody, ReferenceVolume

    bodies = _scene(np.random.default_rng(12))
    model, proj, solver, pins, start = _build_scene(bodies)
    ref = ReferenceArena([ReferenceBody(b["mesh"], SOFT, 0.01, "green") for b in bodies])
    ref.pinned[pins] = True
    ref.pin_velocity[pins] = (0.0, -0.2, 0.0)
    ref.target_position[:] = np.concatenate([b["mesh"].vertices for b in bodies])
    ref.target_stiffness[:] = np.concatenate([b["stiffness"] for b in bodies])
    ref.target_damping[:] = np.concatenate([b["damping"] for b in bodies])
    ref.rest_stretch_inverse[:] = np.concatenate([b["stretch"] for b in bodies])
    volume = ReferenceVolume(np.concatenate([b["weight"] for b in bodies]), recovery_rate=20.0,
                             tolerance=1e-12, max_iterations=60)
    x = np.concatenate([b["x"] for b in bodies])
    v = np.concatenate([b["v"] for b in bodies])
    dt = 0.5 * model.cfl_dt
    steps = 4
    state, control = start()
    for step in range(steps):
        solver.step(state, state, control, dt)
        x, v = ref.step(x, v, dt, tolerance=1e-13, max_iterations=500, volume=volume)
        assert min(proj.last_iterations) > 0
        np.testing.assert_allclose(state.positions(), x, rtol=0, atol=1e-10 * np.abs(x).max(),
                                   err_msg=f"positions after step {step}")
        np.testing.assert_allclose(state.velocities(), v, rtol=0, atol=1e-8 * np.abs(v).max(),
                                   err_msg=f"velocities after step {step}")
    x1, v1 = state.positions(), state.velocities()
    state, control = start()
    for _ in range(steps):
        solver.step(state, state, control, dt)
    assert np.array_equal(state.positions(), x1) and np.array_equal(state.velocities(), v1), "two runs differ"
    alone, _, solver_alone, _, start_alone = _build_scene(bodies[1:])
    state, control = start_alone()
    for _ in range(steps):
        solver_alone.step(state, state, control, dt)
    s = model.body_slice(1)
    assert np.array_equal(state.positions(), x1[s]) and np.array_equal(state.velocities(), v1[s]), \
        "body 1 alone differs from body 1 in the arena"
