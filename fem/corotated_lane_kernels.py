"""Corotated and spline-hardening corotated corner forces on SIMD lanes, in one fused pass: W tets per loop
item (one SIMD register: 16 in f32, 8 in f64 with AVX-512, half that with AVX2).

Irving, Teran, Fedkiw 2004: F = Ds B, signed SVD F = U diag(sigma) V^T (:func:`fem.svd_kernels.signed_svd_lanes`,
McAdams et al. 2011), principal stresses P_hat_i = 2 mu sign(eps_i) D(|eps_i|) + lam tr(eps), eps = sigma - 1,
with the hardening spline D(s) = s (1 + c s^2) below h and k s - b from h on, c = (k - 1) / (3 h^2),
b = 2/3 h (k - 1) (:func:`fem.material_kernels.principal_stress`, kind 1). Kind 0 (corotated) is the same
formula at h = k = 1, where c = b = 0 and D(s) = s exactly. The lanes take (h, c) and form k = 1 + 3 c h^2 and
b = 2 c h^3 (no division). P = U diag(P_hat) V^T, corner forces
G = -V0' P B^T (V0' folded into mu and lam, which P is linear in).

The same work as :func:`fem.force_kernels.deformation_gradients`, the lane SVD and
:func:`fem.force_kernels.elastic_tet_forces_from_svd` together, without their (21, tet_count) scratch: every
intermediate stays in registers, and the corner forces go to the lane buffer of :mod:`fem.lanes` (layouts
there). Rounded differently from those passes, within round-off of them.
"""

import taichi as ti

from . import launch
from .lane_funcs import deformation_gradient, load_block, store_block, stress_corner_forces
from .svd_kernels import signed_svd_lanes


@ti.func
def _principal_stress(sigma, two_mu, lam_trace, h, c, k, b):
    """P_hat_i for one signed stretch sigma_i (lane values); ``lam_trace`` = lam tr(eps)."""
    eps = sigma - 1.0
    s = ti.max(eps, 0.0 - eps)
    d = ti.select(s >= h, k * s - b, s * (1.0 + c * s * s))
    return two_mu * ti.select(eps >= 0.0, d, 0.0 - d) + lam_trace


@ti.func
def corotated_corner_forces(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20,
                            b21, b22, mu, lam, h, c, sweep_count: ti.template(), tiny: ti.template(),
                            converged: ti.template()):
    """The 12 corner-force components (corner 0 xyz, ..., corner 3 xyz) [N] of tets with edge matrix Ds [m],
    B [1/m], Lame parameters times the rest volume V0' mu, V0' lam [Pa m^3], hardening strain h and spline
    coefficient c = (k - 1) / (3 h^2) (corotated: h = 1, c = 0); each argument a lane value."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = deformation_gradient(
        d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22)
    (u00, u01, u02, u10, u11, u12, u20, u21, u22, v00, v01, v02, v10, v11, v12, v20, v21, v22, s0, s1,
     s2) = signed_svd_lanes(f00, f01, f02, f10, f11, f12, f20, f21, f22, sweep_count, tiny, converged)
    # The spline's other constants from h and c: k = 1 + 3 c h^2, b = 2/3 h (k - 1) = 2 c h^3.
    ch2 = c * h * h
    k = 1.0 + 3.0 * ch2
    b = 2.0 * ch2 * h
    two_mu = 2.0 * mu
    lam_trace = lam * (s0 + s1 + s2 - 3.0)
    p0 = _principal_stress(s0, two_mu, lam_trace, h, c, k, b)
    p1 = _principal_stress(s1, two_mu, lam_trace, h, c, k, b)
    p2 = _principal_stress(s2, two_mu, lam_trace, h, c, k, b)
    # P = U diag(p) V^T: P_ij = sum_m U_im p_m V_jm
    w00, w01, w02 = u00 * p0, u01 * p1, u02 * p2
    w10, w11, w12 = u10 * p0, u11 * p1, u12 * p2
    w20, w21, w22 = u20 * p0, u21 * p1, u22 * p2
    return stress_corner_forces(
        w00 * v00 + w01 * v01 + w02 * v02, w00 * v10 + w01 * v11 + w02 * v12, w00 * v20 + w01 * v21 + w02 * v22,
        w10 * v00 + w11 * v01 + w12 * v02, w10 * v10 + w11 * v11 + w12 * v12, w10 * v20 + w11 * v21 + w12 * v22,
        w20 * v00 + w21 * v01 + w22 * v02, w20 * v10 + w21 * v11 + w22 * v12, w20 * v20 + w21 * v21 + w22 * v22,
        b00, b01, b02, b10, b11, b12, b20, b21, b22)


@launch.kernel
def corotated_forces_lanes(x: ti.types.ndarray(ndim=1), tets: ti.types.ndarray(ndim=1),
                           shape: ti.types.ndarray(ndim=1), parameters: ti.types.ndarray(ndim=1), force: ti.types.ndarray(ndim=1),
                           first_block: ti.i32, block_count: ti.i32, width: ti.template(),
                           sweep_count: ti.template(), tiny: ti.template(), converged: ti.template()):
    """Corner forces of the slots of blocks ``first_block`` .. + ``block_count`` into ``force`` (layouts in
    :mod:`fem.lanes`), ``width`` slots per loop item; compile it with ``real_matrix_scalarize`` off
    (:func:`fem.lanes.corner_forces`). Always parallel, in every arena, like the lane SVD."""
    for block in range(block_count):
        base = (first_block + block) * width
        (d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21, b22, mu, lam, h,
         c) = load_block(x, tets, shape, parameters, base, width)
        out = corotated_corner_forces(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20,
                                      b21, b22, mu, lam, h, c, sweep_count, tiny, converged)
        store_block(force, base, out, width)
