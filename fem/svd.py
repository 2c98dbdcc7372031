"""Rotation-variant SVD of deformation gradients (Irving, Teran, Fedkiw, SCA 2004, section 5).

``F = U diag(sigma) V^T`` with U and V proper rotations (det +1) and ``sigma1 >= sigma2 >= |sigma3|``.
Only sigma3 may be negative, and its sign is the sign of det F: an inverted element is reached through the
least deformation by negating the smallest stretch. Constitutive models then only supply principal stresses
P_hat(sigma), and ``P = U diag(P_hat) V^T`` is the first Piola-Kirchhoff stress (see :mod:`fem.materials`).

This is the float64 numpy oracle; the Taichi kernels use the SIMD-lane SVD of :mod:`fem.svd_kernels` on the CPU
and ``ti.svd`` on CUDA, both following the same convention.
"""

from __future__ import annotations

import numpy as np


def signed_svd(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-variant SVD of deformation gradients.

    F: deformation gradients, shape (..., 3, 3), dimensionless.
    Returns (U, sigma, V): rotations U, V of shape (..., 3, 3) with det +1, and signed principal stretches
    sigma of shape (..., 3), sorted so that sigma1 >= sigma2 >= |sigma3| with sign(sigma3) = sign(det F).
    """
    F = np.asarray(F, dtype=np.float64)
    if F.ndim < 2 or F.shape[-2:] != (3, 3):
        raise ValueError(f"signed_svd.F: expected shape (..., 3, 3), got {F.shape}")
    U, sigma, Vh = np.linalg.svd(F)
    V = np.swapaxes(Vh, -1, -2).copy()
    # numpy returns orthogonal factors with either determinant. Turning a reflection into a rotation by
    # flipping its third column moves the sign onto sigma3, the smallest stretch; flipping both factors
    # leaves sigma3 positive, as det F = det U * prod(sigma) * det V requires.
    flip_u = np.where(np.linalg.det(U) < 0.0, -1.0, 1.0)
    flip_v = np.where(np.linalg.det(V) < 0.0, -1.0, 1.0)
    U[..., :, 2] *= flip_u[..., None]
    V[..., :, 2] *= flip_v[..., None]
    sigma[..., 2] *= flip_u * flip_v
    return U, sigma, V


def first_piola_from_principal(U: np.ndarray, P_hat: np.ndarray, V: np.ndarray) -> np.ndarray:
    """First Piola-Kirchhoff stress ``U diag(P_hat) V^T`` [Pa].

    U, V: rotations from :func:`signed_svd`, shape (..., 3, 3).
    P_hat: principal stresses [Pa], shape (..., 3).
    Returns shape (..., 3, 3).
    """
    U = np.asarray(U, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    P_hat = np.asarray(P_hat, dtype=np.float64)
    # Scaling the columns of U by P_hat is U diag(P_hat) without building the diagonal matrices.
    return (U * P_hat[..., None, :]) @ np.swapaxes(V, -1, -2)
