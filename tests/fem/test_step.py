"""The Taichi arena and step against independent references.

- every kernel against the float64 numpy twin (fem.reference) over several steps, all four materials, both
  damping models, pins, per-body accelerations and a rest-state stretch;
- the patch test: affine motion gives zero interior forces and -P N A / 3 per boundary face;
- zero net force and torque per tet; rotation invariance; force = -gradient of the kernel's own energy;
- bitwise reproducibility, and bodies stepping exactly alike alone or together in one arena;
- non-finite states are caught and named.
"""

import numpy as np
import pytest

from fem.generators import bcc_tet_mesh, box_tet_mesh
from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean, first_piola
from fem.mesh import TetMesh
from fem.reference import ReferenceArena, ReferenceBody

MATERIALS = [
    Corotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0),
    HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1100.0, hardening_strain=0.05,
                       hardening_factor=5.0),
    StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.3, density=900.0),
    NeoHookeanExtrapolated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0, j_threshold=0.6),
]


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _build(bodies, **solver_kwargs):
    from fem.model import ModelBuilder
    from fem.solver import Solver

    builder = ModelBuilder()
    for i, (mesh, material, damping, damping_model) in enumerate(bodies):
        builder.add_body(mesh, material, name=f"b{i}", damping=damping, damping_model=damping_model)
    model = builder.finalize()
    return model, Solver(model, **solver_kwargs)


def _jelly_mesh(rng, cells=(3, 2, 2), size=(0.3, 0.2, 0.2), noise=0.15):
    """A box mesh with jittered interior vertices (random, non-uniform tets)."""
    mesh = box_tet_mesh(cells, size)
    x = mesh.vertices.copy()
    h = min(s / c for s, c in zip(size, cells))
    interior = np.setdiff1d(np.arange(mesh.vertex_count), mesh.boundary_vertices)
    x[interior] += noise * h * rng.uniform(-1, 1, (interior.size, 3))
    return TetMesh(x, mesh.tets, name="jelly")


def test_step_matches_numpy_twin(taichi_f64):
    rng = np.random.default_rng(1)
    meshes = [_jelly_mesh(rng), bcc_tet_mesh((2, 2, 1), 0.1), _jelly_mesh(rng, (2, 2, 2), (0.2, 0.2, 0.2)),
              box_tet_mesh((2, 1, 1), (0.2, 0.1, 0.1))]
    specs = [(mesh, mat, 0.02 * (i + 1) / 4, "diagonal" if i % 2 == 0 else "green")
             for i, (mesh, mat) in enumerate(zip(meshes, MATERIALS))]
    model, solver = _build(specs, cg_tolerance=1e-13, cg_max_iterations=500)
    ref = ReferenceArena([ReferenceBody(*s) for s in specs])
    state, control = model.state(), model.control()
    x = model.host_rest_positions + 0.03 * rng.standard_normal((model.vertex_count, 3))
    v = 0.5 * rng.standard_normal((model.vertex_count, 3))
    state.set(positions=x, velocities=v)
    pins = np.array([0, 5, model.bodies[2].vertex_start + 3])
    pin_velocity = rng.standard_normal((pins.size, 3))
    control.pin(pins, velocity=pin_velocity)
    ref.pinned[pins] = True
    ref.pin_velocity[pins] = pin_velocity
    control.set_body_acceleration(1, (0.5, 2.0, -1.0))
    ref.body_acceleration[1] = (0.5, 2.0, -1.0)
    stretch = np.broadcast_to(np.eye(3), (model.tet_count, 3, 3)).copy()
    sym = rng.uniform(-0.1, 0.1, (model.tet_count, 3, 3))
    stretch += 0.5 * (sym + np.transpose(sym, (0, 2, 1)))
    control.set_rest_stretch_inverse(stretch)
    ref.rest_stretch_inverse[:] = stretch
    springs = rng.random(model.vertex_count) < 0.3
    targets = dict(positions=model.host_rest_positions + 0.01 * rng.standard_normal((model.vertex_count, 3)),
                   velocities=0.1 * rng.standard_normal((model.vertex_count, 3)),
                   stiffness=np.where(springs, rng.uniform(1e2, 1e6, model.vertex_count), 0.0),
                   damping=np.where(springs, rng.uniform(0.0, 50.0, model.vertex_count), 0.0))
    control.set_targets(**targets)
    ref.target_position[:], ref.target_velocity[:] = targets["positions"], targets["velocities"]
    ref.target_stiffness[:], ref.target_damping[:] = targets["stiffness"], targets["damping"]

    f_ref, _ = ref.elastic_forces(x)
    f_ti = solver.forces(state, control)
    assert np.abs(f_ref).max() > 1.0
    np.testing.assert_allclose(f_ti, f_ref, rtol=0, atol=1e-10 * np.abs(f_ref).max(), err_msg="elastic forces")
    e_ref = ref.tet_energies(x)
    np.testing.assert_allclose(solver.tet_energies(state, control), e_ref, rtol=1e-10, atol=1e-14,
                               err_msg="tet energies")
    d_ref = ref.damping_forces(v, ref.elastic_forces(x)[1])
    d_ti = solver.damping_forces(state, control)
    np.testing.assert_allclose(d_ti, d_ref, rtol=0, atol=1e-10 * np.abs(d_ref).max(), err_msg="damping forces")

    dt = 0.5 * model.cfl_dt
    for step in range(6):
        solver.step(state, state, control, dt)
        x, v = ref.step(x, v, dt, tolerance=1e-13, max_iterations=500)
        scale_x, scale_v = np.abs(x).max(), np.abs(v).max()
        np.testing.assert_allclose(state.positions(), x, rtol=0, atol=1e-11 * scale_x,
                                   err_msg=f"positions after step {step}")
        np.testing.assert_allclose(state.velocities(), v, rtol=0, atol=1e-9 * scale_v,
                                   err_msg=f"velocities after step {step}")
        assert np.all(state.velocities()[pins] == pin_velocity)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: type(m).__name__)
def test_patch_test(taichi_f64, material):
    """x = A X + b on every node: interior forces vanish, boundary nodes get -P N A / 3 per face."""
    rng = np.random.default_rng(2)
    mesh = _jelly_mesh(rng, (3, 3, 2), (0.3, 0.3, 0.2))
    model, solver = _build([(mesh, material, 0.0, "diagonal")])
    A = np.eye(3) + 0.2 * rng.uniform(-1, 1, (3, 3))
    state, control = model.state(), model.control()
    state.set(positions=mesh.vertices @ A.T + np.array([1.0, -2.0, 0.5]))
    forces = solver.forces(state, control)
    P = first_piola(material, A[None])[0]
    expected = np.zeros_like(forces)
    faces = mesh.boundary_faces
    p = mesh.vertices[faces]
    area_normal = 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # N A, outward
    for k in range(3):
        np.add.at(expected, faces[:, k], -(area_normal @ P.T) / 3.0)
    scale = np.abs(expected).max()
    assert scale > 1.0
    interior = np.setdiff1d(np.arange(mesh.vertex_count), mesh.boundary_vertices)
    assert interior.size > 0
    # ti.svd runs a fixed number of Jacobi sweeps: it leaves off-diagonal residuals of about 1e-12 |F|,
    # which tilt U and V by residual / (sigma_i - sigma_j), i.e. about 1e-10 relative in P (measured).
    np.testing.assert_allclose(forces[interior], 0.0, atol=1e-9 * scale)
    np.testing.assert_allclose(forces, expected, rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: type(m).__name__)
def test_tet_forces_balance_and_rotate(taichi_f64, material):
    """Per tet: corner forces sum to zero and carry no torque; rotating the body rotates the forces."""
    rng = np.random.default_rng(3)
    mesh = _jelly_mesh(rng)
    model, solver = _build([(mesh, material, 0.0, "diagonal")])
    state, control = model.state(), model.control()
    x = mesh.vertices + 0.04 * rng.standard_normal(mesh.vertices.shape)
    x[:5] = x[:5] * np.array([1.0, 1.0, -1.0])  # invert a few tets too
    state.set(positions=x)
    corner = solver.tet_corner_forces(state, control)
    scale = np.abs(corner).max()
    assert scale > 1.0
    np.testing.assert_allclose(corner.sum(axis=1), 0.0, atol=1e-11 * scale)
    corners = x[mesh.tets]
    arm = corners - corners.mean(axis=1, keepdims=True)
    torque = np.cross(arm, corner).sum(axis=1)
    # P F^T = U P_hat sigma U^T is symmetric, so the torque vanishes up to the SVD's ~1e-10 relative error.
    np.testing.assert_allclose(torque, 0.0, atol=1e-9 * scale * np.abs(arm).max())
    forces = solver.forces(state, control)
    R = _random_rotation(rng)
    state.set(positions=x @ R.T + 3.0)
    np.testing.assert_allclose(solver.forces(state, control), forces @ R.T, atol=1e-10 * scale)
    e = solver.tet_energies(state, control)
    state.set(positions=x)
    np.testing.assert_allclose(e, solver.tet_energies(state, control), rtol=1e-10, atol=1e-16)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: type(m).__name__)
def test_kernel_force_is_minus_energy_gradient(taichi_f64, material):
    """Central differences of the kernel's total energy reproduce the kernel's forces (several steps)."""
    rng = np.random.default_rng(4)
    mesh = _jelly_mesh(rng, (2, 2, 1), (0.2, 0.2, 0.1))
    model, solver = _build([(mesh, material, 0.0, "diagonal")])
    state, control = model.state(), model.control()
    x = mesh.vertices + 0.02 * rng.standard_normal(mesh.vertices.shape)
    state.set(positions=x)
    forces = solver.forces(state, control)
    assert np.abs(forces).max() > 1.0
    picks = [(i, k) for i in rng.choice(mesh.vertex_count, 6, replace=False) for k in range(3)]
    errors = {}
    for h in (1e-4, 1e-5, 1e-6):
        worst = 0.0
        for i, k in picks:
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            state.set(positions=xp)
            ep = solver.tet_energies(state, control).sum()
            state.set(positions=xm)
            em = solver.tet_energies(state, control).sum()
            worst = max(worst, abs(-(ep - em) / (2 * h) - forces[i, k]))
        errors[h] = worst / np.abs(forces).max()
    assert min(errors.values()) < 1e-6, errors
    assert errors[1e-5] < errors[1e-4] or errors[1e-4] < 1e-7, errors


def test_reproducible_and_arena_independent(taichi_f64):
    """Two identical runs are bitwise equal; three meshes in one arena step exactly as each alone."""
    rng = np.random.default_rng(5)
    specs = [(_jelly_mesh(rng), MATERIALS[1], 0.01, "diagonal"),
             (bcc_tet_mesh((2, 1, 2), 0.1), MATERIALS[2], 0.02, "green"),
             (_jelly_mesh(rng, (2, 2, 3), (0.2, 0.2, 0.3)), MATERIALS[3], 0.005, "diagonal")]
    starts = [0.05 * rng.standard_normal((m.vertex_count, 3)) for m, *_ in specs]
    kicks = [rng.standard_normal((m.vertex_count, 3)) for m, *_ in specs]
    dt = 1e-4

    def run(selection):
        model, solver = _build([specs[i] for i in selection])
        state, control = model.state(), model.control()
        state.set(positions=model.host_rest_positions + np.concatenate([starts[i] for i in selection]),
                  velocities=np.concatenate([kicks[i] for i in selection]))
        for _ in range(5):
            solver.step(state, state, control, dt)
        return state.positions(), state.velocities(), model

    x_all, v_all, model = run([0, 1, 2])
    x_again, v_again, _ = run([0, 1, 2])
    assert np.array_equal(x_all, x_again) and np.array_equal(v_all, v_again)
    for i in range(3):
        x_one, v_one, _ = run([i])
        sl = model.body_slice(i)
        assert np.array_equal(x_all[sl], x_one), f"body {i} positions differ alone vs in the arena"
        assert np.array_equal(v_all[sl], v_one), f"body {i} velocities differ alone vs in the arena"


def test_free_fall_is_exact(taichi_f64):
    """An undeformed body in gravity falls as a rigid body: x = x0 + v0 t + g t^2 / 2 (Newmark is exact)."""
    mesh = box_tet_mesh((2, 2, 2), (0.2, 0.2, 0.2))
    model, solver = _build([(mesh, MATERIALS[0], 0.05, "diagonal")])
    state, control = model.state(), model.control()
    v0 = np.array([0.3, 1.0, -0.2])
    state.set(velocities=np.broadcast_to(v0, (mesh.vertex_count, 3)))
    dt, steps = 1e-3, 50
    for _ in range(steps):
        solver.step(state, state, control, dt)
    t = dt * steps
    g = np.array([0.0, -9.81, 0.0])
    np.testing.assert_allclose(state.positions(), mesh.vertices + v0 * t + 0.5 * g * t * t, atol=1e-12)
    np.testing.assert_allclose(state.velocities(), np.broadcast_to(v0 + g * t, (mesh.vertex_count, 3)),
                               atol=1e-12)


def test_non_finite_state_is_named(taichi_f64):
    from fem.solver import SimulationError

    specs = [(box_tet_mesh((1, 1, 1), (0.1, 0.1, 0.1)), MATERIALS[0], 0.0, "diagonal")] * 2
    model, solver = _build(specs)
    state, control = model.state(), model.control()
    v = np.zeros((model.vertex_count, 3))
    state.set(velocities=v)
    state.v[model.bodies[1].vertex_start + 2] = [np.nan, 0.0, 0.0]
    with pytest.raises(SimulationError, match=r"body 'b1' after step 1"):
        solver.step(state, state, control, 1e-4)


def test_advance_respects_cfl_and_strain_rate(taichi_f64):
    mesh = box_tet_mesh((2, 2, 2), (0.2, 0.2, 0.2))
    model, solver = _build([(mesh, MATERIALS[1], 0.0, "diagonal")], cfl=0.5, max_strain_per_step=0.01)
    state, control = model.state(), model.control()
    # Hardening tangent lam + 2 k mu sets the rest CFL: h_min sqrt(rho / (lam + 2 k mu)).
    mat = MATERIALS[1]
    expected = mesh.min_altitudes.min() * np.sqrt(mat.density / (mat.lam + 2 * mat.hardening_factor * mat.mu))
    assert model.cfl_dt == pytest.approx(expected, rel=1e-12)
    assert solver.advance(state, control, 1e-2) == int(np.ceil(1e-2 / (0.5 * expected)))
    # A stretching velocity field v = a (x, 0, 0) has |F_dot| = a: the strain-rate limit takes over.
    a = 50.0
    state.set(velocities=np.stack([a * mesh.vertices[:, 0], 0 * mesh.vertices[:, 0], 0 * mesh.vertices[:, 0]], 1))
    assert solver.stable_dt(state, control) == pytest.approx(min(0.5 * expected, 0.01 / a), rel=1e-9)


IMPORT_FIRST = """
import numpy as np
import collision, fem.solver  # imported before the backend is initialised, on purpose
from fem import backend
backend.init(precision="f64", threads=1)
from fem.generators import box_tet_mesh
from fem.materials import Corotated
from fem.model import ModelBuilder
mesh = box_tet_mesh((1, 1, 1), (0.1, 0.1, 0.1), origin=(0.0, 1.0, 0.0))
builder = ModelBuilder()
builder.add_body(mesh, Corotated(youngs_modulus=1e5, poisson_ratio=0.3))
model = builder.finalize()
solver = fem.solver.Solver(model)
state, control = model.state(), model.control()
plane = collision.ColliderPlane(point=(0.0, 0.1, 0.0), normal=(0.0, 1.0, 0.0))
for _ in range(10):
    solver.step(state, state, control, 1e-3, colliders=[plane])
t = 1e-2
print(np.abs(state.positions() - (mesh.vertices + 0.5 * np.array([0.0, -9.81, 0.0]) * t * t)).max())
"""


def test_precision_does_not_depend_on_import_order(tmp_path):
    """Kernel vector arguments typed at import time would be float32 if the modules were imported before
    backend.init(precision="f64"); free fall must still be exact to float64 round-off."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    script = tmp_path / "import_first.py"
    script.write_text(IMPORT_FIRST)
    done = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": root})
    assert done.returncode == 0, done.stderr
    assert float(done.stdout.strip().splitlines()[-1]) < 1e-13


def test_invariant_pass_matches_the_svd_pass(taichi_f64):
    """A Model of neo-Hookean bodies only takes the SVD-free pass (P = a F + b cof F); its corner forces and
    energies equal those of the same bodies in an arena that needs the SVD, inverted tets included."""
    rng = np.random.default_rng(11)
    meshes = [_jelly_mesh(rng), _jelly_mesh(rng, (2, 2, 2), (0.2, 0.2, 0.2))]
    invariant = [(meshes[0], MATERIALS[2], 0.01, "green"), (meshes[1], MATERIALS[3], 0.0, "diagonal")]
    model_a, solver_a = _build(invariant)
    model_b, solver_b = _build(invariant + [(box_tet_mesh((1, 1, 1), (0.1, 0.1, 0.1)), MATERIALS[0], 0.0,
                                             "diagonal")])
    assert not model_a.needs_svd and model_b.needs_svd
    x = model_a.host_rest_positions + 0.03 * rng.standard_normal(model_a.host_rest_positions.shape)
    # Mirror one corner of tet 0 through its opposite face's centroid: that tet is inverted.
    x[model_a.host_tets[0, 0]] = x[model_a.host_tets[0, 1:]].mean(axis=0) * 2 - x[model_a.host_tets[0, 0]]
    state_a, control_a = model_a.state(), model_a.control()
    state_b, control_b = model_b.state(), model_b.control()
    state_a.set(positions=x)
    state_b.set(positions=np.concatenate([x, model_b.host_rest_positions[model_a.vertex_count:]]))
    T = model_a.tet_count
    corner_a = solver_a.tet_corner_forces(state_a, control_a)
    corner_b = solver_b.tet_corner_forces(state_b, control_b)[:T]
    assert np.abs(corner_a).max() > 1.0
    J = np.linalg.det(_deformation_gradients(model_a, x))
    assert (J < 0).any(), "the test must cover inverted tets"
    np.testing.assert_allclose(corner_a, corner_b, rtol=0, atol=1e-11 * np.abs(corner_a).max())
    energy_a = solver_a.tet_energies(state_a, control_a)
    energy_b = solver_b.tet_energies(state_b, control_b)[:T]
    np.testing.assert_allclose(energy_a, energy_b, rtol=1e-11, atol=1e-14 * np.abs(energy_a).max())


def _deformation_gradients(model, x):
    """F = Ds Dm^-1 per tet of ``model`` at positions ``x`` (float64 numpy)."""
    tets = model.host_tets
    ds = np.stack([x[tets[:, k]] - x[tets[:, 0]] for k in (1, 2, 3)], axis=-1)
    return ds @ model.host_rest_inverse
