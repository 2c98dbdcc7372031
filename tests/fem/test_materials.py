"""Independent checks of fem.svd and fem.materials: finite differences, closed forms, invariances.

Closed forms are those of fem-anchors section 5.1; finite differences are central, swept over step sizes so
that a wrong derivative (large error at every step) and a non-smooth one (no quadratic decrease) both fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem.materials import (
    MATERIAL_KINDS,
    Corotated,
    HardeningCorotated,
    NeoHookeanExtrapolated,
    StableNeoHookean,
    energy_density_of_F,
    first_piola,
    lame_parameters,
    material_from_dict,
)
from fem.svd import first_piola_from_principal, signed_svd

SEED = 20040801
STEPS = (1e-3, 1e-4, 1e-5, 1e-6)
# Below this relative error a difference quotient is at round-off and cannot show its convergence order.
ROUND_OFF = 1e-9

MATERIALS = {
    "corotated": Corotated(youngs_modulus=3e4, poisson_ratio=0.3),
    "hardening": HardeningCorotated(youngs_modulus=2e4, poisson_ratio=0.2, hardening_strain=0.5,
                                    hardening_factor=4.0),
    "snh": StableNeoHookean(youngs_modulus=3e4, poisson_ratio=0.45),
    "nh": NeoHookeanExtrapolated(youngs_modulus=3e4, poisson_ratio=0.4, j_threshold=0.25),
}


@pytest.fixture(params=sorted(MATERIALS))
def material(request):
    return MATERIALS[request.param]


# ----------------------------------------------------------------------------------------------- helpers


def random_rotations(rng, n):
    """Uniformly random proper rotations, shape (n, 3, 3)."""
    Q, R = np.linalg.qr(rng.standard_normal((n, 3, 3)))
    Q = Q * np.sign(np.diagonal(R, axis1=-2, axis2=-1))[:, None, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1.0
    return Q


def from_stretches(rng, stretches):
    """R1 diag(s) R2 for each row s of ``stretches`` (n, 3), with random rotations R1, R2."""
    stretches = np.asarray(stretches, dtype=float)
    n = len(stretches)
    return random_rotations(rng, n) @ (stretches[:, :, None] * np.eye(3)) @ random_rotations(rng, n)


def well_separated(F, min_gap=0.05):
    """True where the signed stretches of F are pairwise apart (the signed-SVD energy is smooth there)."""
    _, s, _ = signed_svd(F)
    gaps = [np.abs(s[:, 0] - s[:, 1]), np.abs(s[:, 1] - np.abs(s[:, 2])), np.abs(s[:, 1] + s[:, 2])]
    return np.min(gaps, axis=0) > min_gap


def near_identity(rng, n, scale=0.25):
    """Random F = I + scale * noise with det F > 0.5 and separated singular values, shape (n, 3, 3)."""
    out = []
    while len(out) < n:
        F = np.eye(3) + scale * rng.standard_normal((4 * n, 3, 3))
        F = F[(np.linalg.det(F) > 0.5) & well_separated(F)]
        out.extend(F)
    return np.array(out[:n])


def deformation_cases(name):
    """The deformation gradients the force = -gradient check runs on, by case name."""
    rng = np.random.default_rng(SEED)
    cases = {
        "near_identity": near_identity(rng, 4),
        "inverted": from_stretches(rng, [[1.1, 0.9, -0.7], [1.1, 0.9, -0.7], [1.3, 0.8, -0.4]]),
        "near_flat": from_stretches(rng, [[1.2, 0.8, 1e-3], [1.2, 0.8, 1e-3]]),
        "compressed": from_stretches(rng, [[0.9, 0.6, 0.3]]),
    }
    if name == "hardening":
        cases["beyond_threshold"] = from_stretches(rng, [[1.7, 0.95, 0.35], [1.8, 1.2, -0.3]])
    return cases


def central_differences(fun, X, h):
    """Central differences of fun over the entries of X (M, *shape); returns (M, *shape, *out)."""
    M, shape = X.shape[0], X.shape[1:]
    n = int(np.prod(shape))
    basis = np.eye(n).reshape((n,) + shape)
    plus = fun((X[:, None] + h * basis).reshape((M * n,) + shape))
    minus = fun((X[:, None] - h * basis).reshape((M * n,) + shape))
    diff = (plus - minus) / (2.0 * h)
    return diff.reshape((M,) + shape + diff.shape[1:])


def relative_errors(exact, approx):
    axes = tuple(range(1, exact.ndim))
    return np.linalg.norm(approx - exact, axis=axes) / np.linalg.norm(exact, axis=axes)


def assert_fd_matches(exact, fd_by_step, label):
    """Relative error < 1e-6 at the best step, and a ~quadratic drop from h = 1e-3 to 1e-4."""
    errors = np.array([relative_errors(exact, fd) for fd in fd_by_step])  # (steps, M)
    best = errors.min(axis=0)
    assert np.all(best < 1e-6), f"{label}: best relative errors {best}"
    resolved = errors[0] > ROUND_OFF
    ratio = errors[0][resolved] / errors[1][resolved]
    assert np.all(ratio > 50.0), f"{label}: error ratio h=1e-3 / h=1e-4 is {ratio} (errors {errors.T})"


# -------------------------------------------------------------------------------------------- signed SVD


def svd_samples():
    rng = np.random.default_rng(SEED)
    random = rng.standard_normal((50, 3, 3))
    inverted = random.copy()
    inverted[np.linalg.det(inverted) > 0, 0, :] *= -1.0
    rank2 = rng.standard_normal((20, 3, 2)) @ rng.standard_normal((20, 2, 3))
    zero = np.zeros((1, 3, 3))
    return {"random": random, "inverted": inverted, "rank2": rank2, "zero": zero}


@pytest.mark.parametrize("case", ["random", "inverted", "rank2", "zero"])
def test_signed_svd_convention(case):
    F = svd_samples()[case]
    U, s, V = signed_svd(F)
    assert np.allclose(np.linalg.det(U), 1.0, rtol=0.0, atol=1e-12)
    assert np.allclose(np.linalg.det(V), 1.0, rtol=0.0, atol=1e-12)
    assert np.all(s[:, 0] >= s[:, 1]) and np.all(s[:, 1] >= np.abs(s[:, 2]))
    assert np.all(s[:, :2] >= 0.0)
    scale = np.maximum(np.linalg.norm(F, axis=(1, 2)), 1.0)
    reconstruction = U @ (s[:, :, None] * np.eye(3)) @ np.swapaxes(V, 1, 2)
    assert np.all(np.linalg.norm(reconstruction - F, axis=(1, 2)) < 1e-12 * scale)
    if case in ("random", "inverted"):
        assert np.array_equal(np.sign(s[:, 2]), np.sign(np.linalg.det(F)))
    else:
        # det F is zero up to round-off, so sigma3 is too (its sign is then arbitrary).
        assert np.all(np.abs(s[:, 2]) < 1e-12 * scale)
    if case == "inverted":
        assert np.all(s[:, 2] < 0.0)


def test_signed_svd_keeps_leading_shape():
    F = svd_samples()["random"][:6].reshape(2, 3, 3, 3)
    U, s, V = signed_svd(F)
    assert U.shape == V.shape == (2, 3, 3, 3) and s.shape == (2, 3, 3)
    _, s1, _ = signed_svd(F[1, 2])
    assert s1.shape == (3,) and np.allclose(s1, s[1, 2], rtol=0.0, atol=1e-14)


def test_signed_svd_rejects_bad_shape():
    with pytest.raises(ValueError, match="signed_svd.F"):
        signed_svd(np.zeros((3, 2)))


def test_first_piola_from_principal_is_u_diag_vt():
    rng = np.random.default_rng(SEED)
    U, V = random_rotations(rng, 5), random_rotations(rng, 5)
    P_hat = rng.standard_normal((5, 3))
    expected = np.array([u @ np.diag(p) @ v.T for u, p, v in zip(U, P_hat, V)])
    assert np.allclose(first_piola_from_principal(U, P_hat, V), expected, rtol=0.0, atol=1e-14)


# ---------------------------------------------------------------------------------- force = -gradient


def test_first_piola_is_energy_gradient(material):
    name = next(key for key, value in MATERIALS.items() if value is material)
    for case, F in deformation_cases(name).items():
        P = first_piola(material, F)
        assert np.all(np.linalg.norm(P, axis=(1, 2)) > 1e-2 * material.youngs_modulus), case
        fd = [central_differences(lambda X: energy_density_of_F(material, X), F, h) for h in STEPS]
        assert_fd_matches(P, fd, f"{name} {case}")


def principal_cases(name):
    rng = np.random.default_rng(SEED + 1)
    random = 0.5 + rng.random((40, 3))
    inverted = np.array([[1.1, 0.9, -0.7], [1.3, 0.6, -0.2], [0.8, 0.5, -1.2], [1.5, 1.2, -0.05]])
    cases = {"random": random, "inverted": inverted}
    if name == "hardening":
        # Beyond |eps| = h on both sides, plus a mix of soft and hard components.
        cases["beyond_threshold"] = np.array([[1.7, 0.95, 0.35], [1.8, 1.2, -0.3], [2.2, 0.2, 0.6]])
    if name == "hardening":
        h = MATERIALS[name].hardening_strain
        # The tangent jumps at |eps| = h (C1 stress); a difference quotient across it is only first order.
        cases = {case: s[np.all(np.abs(np.abs(s - 1.0) - h) > 0.01, axis=1)] for case, s in cases.items()}
    if name == "nh":
        j0 = MATERIALS[name].j_threshold
        cases = {case: s[np.abs(np.prod(s, axis=1) - j0) > 0.01] for case, s in cases.items()}
    return cases


def test_principal_stress_is_energy_gradient(material):
    name = next(key for key, value in MATERIALS.items() if value is material)
    for case, sigma in principal_cases(name).items():
        assert len(sigma) > 0
        P_hat = material.principal_stress(sigma)
        assert np.all(np.linalg.norm(P_hat, axis=1) > 1e-3 * material.youngs_modulus), case
        fd = [central_differences(material.energy_density, sigma, h) for h in STEPS]
        assert_fd_matches(P_hat, fd, f"{name} {case}")


def test_principal_stress_derivative_is_stress_gradient(material):
    name = next(key for key, value in MATERIALS.items() if value is material)
    for case, sigma in principal_cases(name).items():
        dP = material.principal_stress_derivative(sigma)
        # central_differences gives [m, j, i] = d P_hat_i / d sigma_j.
        fd = [np.swapaxes(central_differences(material.principal_stress, sigma, h), 1, 2) for h in STEPS]
        assert_fd_matches(dP, fd, f"{name} {case}")


def test_energy_is_zero_and_stress_free_at_rest(material):
    ones = np.ones((1, 3))
    assert abs(material.energy_density(ones)[0]) < 1e-12 * material.youngs_modulus
    assert np.all(np.abs(material.principal_stress(ones)) < 1e-10 * material.youngs_modulus)


def test_single_stretch_vector_gives_unbatched_results(material):
    sigma = np.array([1.2, 0.9, -0.4])
    assert material.energy_density(sigma).shape == ()
    assert material.principal_stress(sigma).shape == (3,)
    assert material.principal_stress_derivative(sigma).shape == (3, 3)
    assert np.allclose(material.principal_stress(sigma), material.principal_stress(sigma[None])[0],
                       rtol=1e-15, atol=0.0)


# ----------------------------------------------------------------------------------------- smoothness


def test_hardening_curve_is_c1_at_threshold():
    h, k = 0.5, 4.0
    # nu = 0 makes lam = 0, so P_hat_1 = 2 mu sign(eps) D(|eps|) and dP_11 = 2 mu D'(|eps|) exactly.
    m = HardeningCorotated(youngs_modulus=2e4, poisson_ratio=0.0, hardening_strain=h, hardening_factor=k)
    for side in (1.0, -1.0):
        eps = side * h * np.array([1.0 - 1e-9, 1.0 + 1e-9])
        sigma = np.ones((2, 3))
        sigma[:, 0] += eps
        psi = m.energy_density(sigma)
        P1 = m.principal_stress(sigma)[:, 0]
        dP11 = m.principal_stress_derivative(sigma)[:, 0, 0]
        assert abs(psi[1] - psi[0]) < 1e-7 * abs(psi[0])
        assert abs(P1[1] - P1[0]) < 1e-7 * abs(P1[0])
        assert abs(dP11[1] - dP11[0]) < 1e-7 * abs(dP11[0])
        # D(h) = h (k + 2) / 3 and D'(h) = k (the slope of the hard branch).
        assert P1[0] == pytest.approx(side * 2.0 * m.mu * h * (k + 2.0) / 3.0, rel=1e-8)
        assert dP11[1] == pytest.approx(2.0 * m.mu * k, rel=1e-12)
    # Slope 1 at eps = 0: the soft tangent is plain corotated.
    assert m.principal_stress_derivative(np.ones(3))[0, 0] == pytest.approx(2.0 * m.mu, rel=1e-15)


def test_neo_hookean_extrapolation_is_continuous_at_threshold():
    m = MATERIALS["nh"]
    j0 = m.j_threshold
    J = j0 * np.array([1.0 - 1e-9, 1.0 + 1e-9])
    sigma = np.stack([np.full(2, 0.9), np.full(2, 0.7), J / 0.63], axis=1)
    psi = m.energy_density(sigma)
    P_hat = m.principal_stress(sigma)
    dP = m.principal_stress_derivative(sigma)
    assert abs(psi[1] - psi[0]) < 1e-7 * abs(psi[0])
    assert np.linalg.norm(P_hat[1] - P_hat[0]) < 1e-7 * np.linalg.norm(P_hat[0])
    assert np.linalg.norm(dP[1] - dP[0]) < 1e-7 * np.linalg.norm(dP[0])


def test_neo_hookean_extrapolation_is_active_below_threshold():
    m = MATERIALS["nh"]
    s = np.array([[0.9, 0.6, 0.2], [0.9, 0.6, 0.05]])  # J = 0.108, 0.027 < J0
    J = np.prod(s, axis=1)
    log_barrier = 0.5 * m.mu * (np.sum(s**2, axis=1) - 3.0) - m.mu * np.log(J) + 0.5 * m.lam * np.log(J) ** 2
    # g''' < 0 for lam >= 0, so the quadratic extension lies below the log barrier it replaces.
    assert np.all(m.energy_density(s) < log_barrier - 1e-3 * m.youngs_modulus)


@pytest.mark.parametrize("sigma", [[1.0, 1.0, -0.5], [1.1, 0.9, -0.7], [1.2, 0.8, 0.0]])
def test_flat_and_inverted_elements_are_pushed_back(material, sigma):
    # d psi / d sigma3 < 0: increasing sigma3 (un-inverting) lowers the energy.
    assert material.principal_stress(np.array([sigma]))[0, 2] < -1e-2 * material.youngs_modulus


# ----------------------------------------------------------------------------------------- small strain


def linear_elasticity_tensor(mu, lam):
    d = np.eye(3)
    return (mu * (np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d))
            + lam * np.einsum("ij,kl->ijkl", d, d))


SMALL_STRAIN = [
    *MATERIALS.values(),
    StableNeoHookean(youngs_modulus=1e5, poisson_ratio=-0.3),
    StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.0),
    HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.0, hardening_factor=7.0),
    NeoHookeanExtrapolated(youngs_modulus=3e6, poisson_ratio=0.475),
]


@pytest.mark.parametrize("m", SMALL_STRAIN, ids=lambda m: f"{type(m).__name__}-{m.poisson_ratio}")
def test_tangent_at_rest_is_linear_elasticity(m):
    identity = np.eye(3)[None]
    # central_differences gives [0, k, l, i, j] = d P_ij / d F_kl.
    tangent = np.einsum("klij->ijkl", central_differences(lambda F: first_piola(m, F), identity, 1e-5)[0])
    C = linear_elasticity_tensor(m.mu, m.lam)
    assert np.linalg.norm(tangent - C) < 1e-6 * np.linalg.norm(C)
    # The P-wave modulus C_1111 is the CFL modulus of the linearisation.
    if not isinstance(m, HardeningCorotated):
        assert m.cfl_modulus() == pytest.approx(tangent[0, 0, 0, 0], rel=1e-6)


def test_hardening_cfl_modulus_is_the_hardened_tangent():
    m = MATERIALS["hardening"]
    sigma = np.array([[1.9, 1.0, 0.2], [0.3, 1.7, 1.0]])
    diagonal = np.diagonal(m.principal_stress_derivative(sigma), axis1=1, axis2=2)
    assert m.cfl_modulus() == pytest.approx(diagonal.max(), rel=1e-12)
    assert m.cfl_modulus() == pytest.approx(m.lam + 2.0 * m.hardening_factor * m.mu, rel=1e-15)


def test_snh_remapped_lambda_is_positive_over_the_whole_poisson_range():
    for nu in (-1.0 + 1e-9, -0.5, 0.0, 0.49, 0.5 - 1e-9):
        _, lam_s, alpha, _ = StableNeoHookean(youngs_modulus=1.0, poisson_ratio=nu).kernel_parameters()
        assert lam_s > 0.0 and math.isfinite(alpha)


# ------------------------------------------------------------------------------------------ closed forms


def test_neo_hookean_matches_physbam_closed_form():
    m = MATERIALS["nh"]
    mu, lam = m.mu, m.lam
    rng = np.random.default_rng(SEED + 2)
    F = near_identity(rng, 20, scale=0.3)
    assert np.all(np.linalg.det(F) > m.j_threshold)
    F_inv_T = np.swapaxes(np.linalg.inv(F), 1, 2)
    expected = mu * (F - F_inv_T) + lam * np.log(np.linalg.det(F))[:, None, None] * F_inv_T
    assert np.allclose(first_piola(m, F), expected, rtol=0.0, atol=1e-10 * m.youngs_modulus)

    for s in (0.7, 1.3):  # uniaxial strain
        P = first_piola(m, np.diag([s, 1.0, 1.0])[None])[0]
        diag = [mu * (s - 1.0 / s) + lam * math.log(s) / s, lam * math.log(s), lam * math.log(s)]
        assert np.allclose(P, np.diag(diag), rtol=0.0, atol=1e-10 * m.youngs_modulus)
    for s in (0.8, 1.2):  # hydrostatic
        P = first_piola(m, s * np.eye(3)[None])[0]
        expected = (mu * s - (mu - 3.0 * lam * math.log(s)) / s) * np.eye(3)
        assert np.allclose(P, expected, rtol=0.0, atol=1e-10 * m.youngs_modulus)
    gamma = 0.3  # simple shear: J = 1, P = mu gamma (e1 e2^T + e2 e1^T)
    F = np.eye(3)
    F[0, 1] = gamma
    expected = np.zeros((3, 3))
    expected[0, 1] = expected[1, 0] = mu * gamma
    assert np.allclose(first_piola(m, F[None])[0], expected, rtol=0.0, atol=1e-10 * m.youngs_modulus)


def test_corotated_closed_forms():
    m = MATERIALS["corotated"]
    mu, lam = m.mu, m.lam
    rng = np.random.default_rng(SEED + 3)
    s = np.array([1.2, 0.8, 1.05])
    R = random_rotations(rng, 4)
    expected = R @ (2.0 * mu * np.diag(s - 1.0) + lam * np.sum(s - 1.0) * np.eye(3))
    assert np.allclose(first_piola(m, R @ np.diag(s)), expected, rtol=0.0, atol=1e-10 * m.youngs_modulus)

    _, sigma, _ = signed_svd(np.diag([1.0, 1.0, -1.0]))
    assert np.allclose(sigma, [1.0, 1.0, -1.0], rtol=0.0, atol=1e-15)
    P_hat = m.principal_stress(sigma)
    assert P_hat[2] == pytest.approx(-4.0 * mu - 2.0 * lam, rel=1e-14)
    assert np.allclose(P_hat[:2], -2.0 * lam, rtol=1e-14)


def test_rotation_is_stress_free(material):
    R = random_rotations(np.random.default_rng(SEED + 4), 10)
    assert np.all(np.abs(energy_density_of_F(material, R)) < 1e-10 * material.youngs_modulus)
    assert np.all(np.abs(first_piola(material, R)) < 1e-10 * material.youngs_modulus)


# ------------------------------------------------------------------------------------------- invariance


def test_rotation_invariance(material):
    rng = np.random.default_rng(SEED + 5)
    F = np.concatenate([near_identity(rng, 5), from_stretches(rng, [[1.3, 0.9, -0.5], [1.2, 0.8, 1e-3]])])
    R1, R2 = random_rotations(rng, len(F)), random_rotations(rng, len(F))
    psi = energy_density_of_F(material, F)
    assert np.allclose(energy_density_of_F(material, R1 @ F @ R2), psi, rtol=1e-11, atol=0.0)
    P = first_piola(material, F)
    rotated = first_piola(material, R1 @ F @ R2)
    assert np.all(np.linalg.norm(rotated - R1 @ P @ R2, axis=(1, 2)) < 1e-10 * np.linalg.norm(P, axis=(1, 2)))


def test_hardening_with_unit_factor_is_corotated():
    rng = np.random.default_rng(SEED + 6)
    sigma = np.concatenate([0.2 + 2.0 * rng.random((30, 3)), [[1.1, 0.9, -0.7]]])
    plain = Corotated(youngs_modulus=3e4, poisson_ratio=0.3)
    flat = HardeningCorotated(youngs_modulus=3e4, poisson_ratio=0.3, hardening_strain=0.2,
                              hardening_factor=1.0)
    assert np.allclose(flat.energy_density(sigma), plain.energy_density(sigma), rtol=1e-13, atol=0.0)
    assert np.allclose(flat.principal_stress(sigma), plain.principal_stress(sigma), rtol=1e-13, atol=1e-10)
    assert np.allclose(flat.principal_stress_derivative(sigma), plain.principal_stress_derivative(sigma),
                       rtol=1e-13, atol=0.0)


# ------------------------------------------------------------------------------------- parameters, kinds


def test_lame_parameters():
    mu, lam = lame_parameters(2.6e4, 0.3)
    assert mu == pytest.approx(1e4, rel=1e-15)
    assert lam == pytest.approx(2.6e4 * 0.3 / (1.3 * 0.4), rel=1e-15)
    m = Corotated(youngs_modulus=2.6e4, poisson_ratio=0.3)
    assert (m.mu, m.lam) == (mu, lam)


def test_kernel_parameters_and_kinds():
    c, hc, snh, nh = (MATERIALS[key] for key in ("corotated", "hardening", "snh", "nh"))
    assert c.kernel_parameters() == (c.mu, c.lam, 0.0, 0.0)
    assert hc.kernel_parameters() == (hc.mu, hc.lam, 0.5, 4.0)
    mu_s, lam_s = 4.0 * snh.mu / 3.0, snh.lam + 5.0 * snh.mu / 6.0
    assert snh.kernel_parameters() == pytest.approx((mu_s, lam_s, 1.0 + 0.75 * mu_s / lam_s, 0.0), rel=1e-15)
    assert nh.kernel_parameters() == (nh.mu, nh.lam, 0.25, 0.0)
    assert {kind: cls.kind for kind, cls in MATERIAL_KINDS.items()} == {0: 0, 1: 1, 2: 2, 3: 3}
    assert [MATERIAL_KINDS[k] for k in range(4)] == [Corotated, HardeningCorotated, StableNeoHookean,
                                                     NeoHookeanExtrapolated]


BASE = dict(youngs_modulus=1e4, poisson_ratio=0.3)
INVALID = [
    (Corotated, dict(youngs_modulus=0.0), "youngs_modulus"),
    (Corotated, dict(youngs_modulus=-1.0), "youngs_modulus"),
    (Corotated, dict(youngs_modulus=math.nan), "youngs_modulus"),
    (Corotated, dict(youngs_modulus=math.inf), "youngs_modulus"),
    (Corotated, dict(youngs_modulus="stiff"), "youngs_modulus"),
    (Corotated, dict(poisson_ratio=0.5), "poisson_ratio"),
    (Corotated, dict(poisson_ratio=-1.0), "poisson_ratio"),
    (Corotated, dict(poisson_ratio=math.nan), "poisson_ratio"),
    (StableNeoHookean, dict(poisson_ratio=0.5), "poisson_ratio"),
    (StableNeoHookean, dict(poisson_ratio=-1.0), "poisson_ratio"),
    (Corotated, dict(density=0.0), "density"),
    (Corotated, dict(density=-1000.0), "density"),
    (Corotated, dict(density=math.nan), "density"),
    (HardeningCorotated, dict(hardening_strain=0.0), "hardening_strain"),
    (HardeningCorotated, dict(hardening_strain=-0.1), "hardening_strain"),
    (HardeningCorotated, dict(hardening_strain=math.nan), "hardening_strain"),
    (HardeningCorotated, dict(hardening_factor=0.99), "hardening_factor"),
    (HardeningCorotated, dict(hardening_factor=math.inf), "hardening_factor"),
    (NeoHookeanExtrapolated, dict(j_threshold=0.0), "j_threshold"),
    (NeoHookeanExtrapolated, dict(j_threshold=1.0), "j_threshold"),
    (NeoHookeanExtrapolated, dict(j_threshold=math.nan), "j_threshold"),
]


@pytest.mark.parametrize("cls, bad, field", INVALID,
                         ids=[f"{cls.__name__}-{field}={bad[field]!r}" for cls, bad, field in INVALID])
def test_invalid_parameters_are_rejected(cls, bad, field):
    with pytest.raises(ValueError, match=rf"^{cls.__name__}\.{field}: expected "):
        cls(**{**BASE, **bad})


def test_poisson_ratio_message_format():
    with pytest.raises(ValueError) as info:
        Corotated(youngs_modulus=1e4, poisson_ratio=0.5)
    assert str(info.value) == "Corotated.poisson_ratio: expected -1 < nu < 0.5, got 0.5"


def test_fields_are_keyword_only_and_frozen():
    with pytest.raises(TypeError):
        Corotated(1e4, 0.3)
    m = Corotated(youngs_modulus=1e4, poisson_ratio=0.3)
    with pytest.raises(AttributeError):
        m.youngs_modulus = 2e4
    assert m.density == 1000.0


def test_material_from_dict():
    m = material_from_dict({"model": "hardening_corotated", "youngs_modulus": 2e4, "poisson_ratio": 0.0,
                            "hardening_factor": 7.0, "density": 1100.0})
    assert m == HardeningCorotated(youngs_modulus=2e4, poisson_ratio=0.0, hardening_factor=7.0,
                                   density=1100.0)
    for name, cls in [("corotated", Corotated), ("stable_neo_hookean", StableNeoHookean),
                      ("neo_hookean_extrapolated", NeoHookeanExtrapolated)]:
        assert type(material_from_dict({"model": name, **BASE})) is cls
    with pytest.raises(ValueError, match="model.*'rubber'"):
        material_from_dict({"model": "rubber", **BASE})
    with pytest.raises(ValueError, match="model"):
        material_from_dict(dict(BASE))
    with pytest.raises(ValueError, match="hardening_factor"):
        material_from_dict({"model": "corotated", "hardening_factor": 4.0, **BASE})
    with pytest.raises(ValueError, match="poisson_ratio"):
        material_from_dict({"model": "corotated", "youngs_modulus": 1e4})
    with pytest.raises(ValueError, match="NeoHookeanExtrapolated.j_threshold"):
        material_from_dict({"model": "neo_hookean_extrapolated", "j_threshold": 2.0, **BASE})
