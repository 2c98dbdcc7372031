"""Taichi versions of the materials of :mod:`fem.materials`, in signed principal stretches.

Each model gives the energy density psi(sigma) [J/m^3] and the principal stresses P_hat_i = d psi / d sigma_i
[Pa] for signed singular values sigma (only sigma_3 may be negative, Irving et al. 2004). The per-tet
parameter vector ``p`` is ``Material.kernel_parameters()``; ``kind`` is ``Material.kind``:

- 0 corotated (Irving 2004), p = (mu, lam, -, -);
- 1 spline-hardening corotated (PhysBAM SPLINE_MODEL), p = (mu, lam, h, k);
- 2 stable neo-Hookean (Smith, de Goes, Kim 2018) with the Lame remap, p = (mu', lam', alpha, -);
- 3 neo-Hookean with the energy-consistent J-threshold extrapolation, p = (mu, lam, J0, -).

Kinds 2 and 3 depend on F only through I_C = |F|^2 and J = det F, so their stress is also written without
an SVD (:func:`invariant_stress_coefficients`): P = a F + b cof(F) with P_hat = a sigma + b dJ the same pair.

The float64 numpy implementation in :mod:`fem.materials` is the oracle these are tested against.
"""


import taichi as ti

KIND_COROTATED = 0
KIND_HARDENING = 1
KIND_STABLE_NEO_HOOKEAN = 2
KIND_NEO_HOOKEAN_EXTRAPOLATED = 3


@ti.func
def _hardening_d(s, h, k):
    """Spline D(s) for s = |eps| >= 0: s(1 + c s^2) below h, k s - b above (C1 at h)."""
    c = (k - 1.0) / (3.0 * h * h)
    b = 2.0 / 3.0 * h * (k - 1.0)
    result = s * (1.0 + c * s * s)
    if s >= h:
        result = k * s - b
    return result


@ti.func
def _hardening_d_integral(s, h, k):
    """Antiderivative of D with value 0 at s = 0."""
    c = (k - 1.0) / (3.0 * h * h)
    b = 2.0 / 3.0 * h * (k - 1.0)
    result = 0.5 * s * s + 0.25 * c * s * s * s * s
    if s >= h:
        at_h = 0.5 * h * h + 0.25 * c * h * h * h * h
        result = at_h + 0.5 * k * (s * s - h * h) - b * (s - h)
    return result


@ti.func
def _nh_volume_terms(J, mu, lam, j0):
    """g~(J), g~'(J) for g(J) = -mu log J + lam/2 log^2 J, Taylor-extended (2nd order) below J0."""
    g = 0.0
    dg = 0.0
    if J >= j0:
        log_j = ti.log(J)
        g = -mu * log_j + 0.5 * lam * log_j * log_j
        dg = (lam * log_j - mu) / J
    else:
        log0 = ti.log(j0)
        g0 = -mu * log0 + 0.5 * lam * log0 * log0
        d1 = (lam * log0 - mu) / j0
        d2 = (mu + lam - lam * log0) / (j0 * j0)
        dj = J - j0
        g = g0 + d1 * dj + 0.5 * d2 * dj * dj
        dg = d1 + d2 * dj
    return g, dg


@ti.func
def needs_svd(kind):
    """Whether a model of ``kind`` needs the SVD of F (the corotated ones) or only I_C and J."""
    return kind == KIND_COROTATED or kind == KIND_HARDENING


@ti.func
def invariant_stress_coefficients(kind, p, ic, J):
    """(a, b) with P = a F + b cof(F) (P_hat = a sigma + b dJ) for kinds 2 and 3, from I_C and J."""
    a = p[0]
    b = 0.0
    if kind == KIND_STABLE_NEO_HOOKEAN:
        a = p[0] * (1.0 - 1.0 / (ic + 1.0))
        b = p[1] * (J - p[2])
    else:
        _, dg = _nh_volume_terms(J, p[0], p[1], p[2])
        b = dg
    return a, b


@ti.func
def invariant_energy_density(kind, p, ic, J):
    """psi [J/m^3] of kinds 2 and 3 from I_C and J, zero at F = I."""
    mu = p[0]
    lam = p[1]
    result = 0.0
    if kind == KIND_STABLE_NEO_HOOKEAN:
        alpha = p[2]
        rest = -0.5 * mu * ti.log(4.0) + 0.5 * lam * (1.0 - alpha) * (1.0 - alpha)
        result = 0.5 * mu * (ic - 3.0) - 0.5 * mu * ti.log(ic + 1.0) + 0.5 * lam * (J - alpha) * (J - alpha) \
            - rest
    else:
        g, _ = _nh_volume_terms(J, mu, lam, p[2])
        result = 0.5 * mu * (ic - 3.0) + g
    return result


@ti.func
def principal_stress(kind, p, sigma):
    """P_hat [Pa], shape (3,), for signed stretches ``sigma`` (3,) and parameters ``p`` (4,)."""
    mu = p[0]
    lam = p[1]
    eps = sigma - 1.0
    trace = eps.sum()
    result = ti.Vector([0.0, 0.0, 0.0])
    if kind == KIND_COROTATED:
        result = 2.0 * mu * eps + lam * trace
    elif kind == KIND_HARDENING:
        for i in ti.static(range(3)):
            s = ti.abs(eps[i])
            sign = 1.0 if eps[i] >= 0.0 else -1.0
            result[i] = 2.0 * mu * sign * _hardening_d(s, p[2], p[3]) + lam * trace
    else:
        J = sigma[0] * sigma[1] * sigma[2]
        dj = ti.Vector([sigma[1] * sigma[2], sigma[0] * sigma[2], sigma[0] * sigma[1]])
        a, b = invariant_stress_coefficients(kind, p, sigma.dot(sigma), J)
        result = a * sigma + b * dj
    return result


@ti.func
def energy_density(kind, p, sigma):
    """psi [J/m^3], zero at sigma = (1, 1, 1)."""
    mu = p[0]
    lam = p[1]
    eps = sigma - 1.0
    trace = eps.sum()
    result = 0.0
    if kind == KIND_COROTATED:
        result = mu * eps.dot(eps) + 0.5 * lam * trace * trace
    elif kind == KIND_HARDENING:
        for i in ti.static(range(3)):
            result += 2.0 * mu * _hardening_d_integral(ti.abs(eps[i]), p[2], p[3])
        result += 0.5 * lam * trace * trace
    else:
        result = invariant_energy_density(kind, p, sigma.dot(sigma), sigma[0] * sigma[1] * sigma[2])
    return result
