"""Rest-state control: the animated pose becomes stress free, the log clamp bounds the rest stretch, and a
held non-physical pose is matched far better with it than with target springs alone."""

import numpy as np
import pytest

from fem.generators import box_tet_mesh
from fem.materials import HardeningCorotated, first_piola
from fem.rest_state import rest_stretch_inverse

MESH = box_tet_mesh((6, 2, 2), (0.6, 0.2, 0.2), name="bar")


def _pose(X, *, squash=0.7, twist=1.2, bend=0.3):
    """A non-affine map: squash along x, twist about x proportional to x, bend in y."""
    x = X[:, 0] * squash
    angle = twist * X[:, 0] / 0.6
    y0, z0 = X[:, 1] - 0.1, X[:, 2] - 0.1
    y = np.cos(angle) * y0 - np.sin(angle) * z0 + 0.1 + bend * X[:, 0] ** 2
    z = np.sin(angle) * y0 + np.cos(angle) * z0 + 0.1
    return np.column_stack([x, y, z])


def test_animated_pose_is_stress_free_without_clamping():
    pose = _pose(MESH.vertices, squash=0.9, twist=0.5, bend=0.2)
    fp_inv, inverted = rest_stretch_inverse(MESH, pose, log_clamp=10.0)
    assert inverted == 0
    material = HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3)
    F = MESH.deformation_gradients(pose)
    assert np.abs(first_piola(material, F)).max() > 1e3  # the pose alone is far from stress free
    P = first_piola(material, F @ fp_inv)
    assert np.abs(P).max() < 1e-9 * material.youngs_modulus
    np.testing.assert_allclose(fp_inv, np.transpose(fp_inv, (0, 2, 1)), atol=1e-15)


@pytest.mark.parametrize("deviatoric", [False, True])
def test_log_clamp_bounds_the_rest_stretch(deviatoric):
    """A pose compressing tets to 1% of their volume: every rest singular value stays in [e^-l, e^l]."""
    pose = MESH.vertices * np.array([1.0, 0.1, 0.1])
    log_clamp = np.log(2.0)
    fp_inv, inverted = rest_stretch_inverse(MESH, pose, log_clamp=log_clamp, deviatoric=deviatoric)
    assert inverted == 0
    fp_singular = 1.0 / np.linalg.eigvalsh(fp_inv)
    assert fp_singular.min() >= np.exp(-log_clamp) * (1 - 1e-12)
    assert fp_singular.max() <= np.exp(log_clamp) * (1 + 1e-12)
    assert (np.linalg.det(fp_inv) > 0).all()
    if deviatoric:  # scaled into the clamp, so the trace of log Fp stays zero: volume kept
        np.testing.assert_allclose(np.linalg.det(fp_inv), 1.0, rtol=1e-12)


def test_inverted_animation_tets_keep_the_meshed_rest_shape():
    pose = MESH.vertices * np.array([1.0, 1.0, -1.0])
    fp_inv, inverted = rest_stretch_inverse(MESH, pose)
    assert inverted == MESH.tet_count
    np.testing.assert_array_equal(fp_inv, np.broadcast_to(np.eye(3), fp_inv.shape))


def test_held_pose_is_matched_with_rest_state_control(taichi_f64):
    """Springs on the surface only (moderate stiffness), the pose held: with rest-state control the body
    settles onto the pose (<= 0.1% of its size); without it the elastic forces fight the springs."""
    from fem.model import ModelBuilder
    from fem.solver import Solver

    pose = _pose(MESH.vertices)
    surface = MESH.boundary_vertices
    size = np.ptp(MESH.vertices, axis=0).max()
    deviations = {}
    for use_rest_state in (True, False):
        builder = ModelBuilder()
        builder.add_body(MESH, HardeningCorotated(youngs_modulus=5e4, poisson_ratio=0.3), damping=0.01,
                         positions=pose)
        model = builder.finalize()
        solver = Solver(model, gravity=(0.0, 0.0, 0.0))
        state, control = model.state(), model.control()
        stiffness = np.zeros(MESH.vertex_count)
        stiffness[surface] = 400.0  # [1/s^2]: a 20 rad/s spring per unit mass
        control.set_targets(positions=pose, velocities=np.zeros_like(pose), stiffness=stiffness, damping=20.0)
        if use_rest_state:
            control.set_rest_stretch_inverse(rest_stretch_inverse(MESH, pose)[0])
        for _ in range(24):
            solver.advance(state, control, 1.0 / 24.0)
        deviations[use_rest_state] = np.linalg.norm(state.positions()[surface] - pose[surface], axis=1).max()
    assert deviations[True] <= 1e-3 * size
    assert deviations[False] > 10.0 * deviations[True]


def test_painted_weight_interpolates_in_log_space():
    """weight 0 keeps the meshed rest shape, weight 1 is full control, weight 1/2 is the matrix square root
    of the full rest stretch (log-space blend), per tet."""
    pose = _pose(MESH.vertices)
    full, _ = rest_stretch_inverse(MESH, pose, log_clamp=10.0)
    weight = np.zeros(MESH.tet_count)
    weight[::2] = 1.0
    weight[1::4] = 0.5
    painted, _ = rest_stretch_inverse(MESH, pose, log_clamp=10.0, weight=weight)
    np.testing.assert_allclose(painted[weight == 1.0], full[weight == 1.0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(painted[weight == 0.0], np.broadcast_to(np.eye(3), painted[weight == 0.0].shape),
                               atol=1e-15)
    half = painted[weight == 0.5]
    np.testing.assert_allclose(half @ half, full[weight == 0.5], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"weight must lie in \[0, 1\]"):
        rest_stretch_inverse(MESH, pose, weight=1.5)


def test_blending_a_rest_stretch_equals_painting_its_weight():
    from fem.rest_state import blend_rest_stretch

    pose = _pose(MESH.vertices)
    weight = np.linspace(0.0, 1.0, MESH.tet_count)
    full, _ = rest_stretch_inverse(MESH, pose)
    painted, _ = rest_stretch_inverse(MESH, pose, weight=weight)
    np.testing.assert_allclose(blend_rest_stretch(full, weight), painted, rtol=0, atol=1e-12)


def test_control_keeps_the_per_tet_constants_of_its_rest_stretch(taichi_f64):
    """Setting Fp^-1 updates B = Dm^-1 Fp^-1, V0 det Fp and the damping coefficients (numpy float64
    reference); a reflected or non-finite Fp^-1 is refused and leaves the Control as it was."""
    from fem.model import ModelBuilder

    material = HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3)
    builder = ModelBuilder()
    builder.add_body(MESH, material, damping=0.01, damping_model="green")
    model = builder.finalize()
    control = model.control()
    fp_inv, _ = rest_stretch_inverse(MESH, _pose(MESH.vertices), log_clamp=np.log(2.0))
    control.set_rest_stretch_inverse(fp_inv)
    volume = MESH.rest_volumes / np.linalg.det(fp_inv)
    np.testing.assert_allclose(control.tet_shape.to_numpy(), MESH.rest_inverse @ fp_inv, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(control.tet_volume.to_numpy(), volume, rtol=1e-13)
    mu, lam = material.mu, material.lam
    np.testing.assert_allclose(control.tet_damping_coefficients.to_numpy(),
                               np.column_stack([2 * 0.01 * mu * volume, 0.01 * lam * volume]), rtol=1e-13)
    before = control.tet_shape.to_numpy()
    bad = fp_inv.copy()
    bad[3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="positive determinant"):
        control.set_rest_stretch_inverse(bad)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        control.set_rest_stretch_inverse(bad)
    np.testing.assert_array_equal(control.tet_shape.to_numpy(), before)
    control.reset()
    np.testing.assert_allclose(control.tet_shape.to_numpy(), MESH.rest_inverse, rtol=1e-15)
