"""SIMD-lane signed 3x3 SVD: many deformation gradients at once, branch-free, one per vector lane.

McAdams, Selle, Tamstorf, Teran, Sifakis 2011, "Computing the Singular Value Decomposition of 3x3 matrices
with minimal branching and elementary floating point operations" (UW-Madison CS TR1690):

1. symmetric eigenproblem of S = A^T A by cyclic Jacobi sweeps with the approximate Givens half angle
   (sec. 2.2: ch = 2 (s_pp - s_qq), sh = s_pq, the fixed pi/4 rotation where gamma sh^2 >= ch^2,
   gamma = 3 + 2 sqrt 2), accumulating V. Each lane stops once its off-diagonal is at S's round-off
   (:func:`converged`) and keeps its values while its block-mates sweep on, up to :func:`sweeps`: a block
   sweeps as long as its slowest lane, and every lane's bits are its own;
2. B = A V with its columns sorted by decreasing norm, swapping with one column negated so V stays a
   rotation (sec. 3);
3. Givens QR of B (sec. 4, the |a1| + rho half angle, ch and sh exchanged where a1 < 0): B = U R with U a
   rotation and R_00, R_11 >= 0, so sigma = diag(R) carries the sign of det A on sigma_3.

The result follows :func:`fem.svd.signed_svd`'s convention: U, V proper rotations, sigma1 >= sigma2 >= |sigma3|
(to round-off), sign(sigma3) = sign(det A).

Every step is a product, sum, comparison, ``ti.select`` or ``ti.max`` on "lane values": a scalar, or a
``ti.Vector`` of W entries standing for W matrices. Compiled with Taichi's ``real_matrix_scalarize`` off, a
W-vector is one LLVM vector (one register: 16 f32 or 8 f64 with AVX-512, 8 or 4 with AVX2; :func:`lane_width`),
so one loop item does W SVDs with SIMD instructions. Taichi 1.7.4 crashes on unary operations and whole-vector
field access of such vectors, hence ``ti.max(x, -x)`` for abs, ``ti.pow(x, 0.5)`` for sqrt (fast-math turns it
into a vector sqrt), and per-lane scalar loads and stores (``../shared/research/simd-svd.md``, Pitfalls).

The sweeps are a run-time loop, not unrolled: unrolled (and on a field), the f32 kernel took 7.5-13 s to compile
under load, as a loop on an ndarray 1.8-2.2 s, at the same speed.

Data: one scratch ``ti.ndarray`` ``svd`` of shape (21, lane_count), lane_count a multiple of W: rows 0-8 hold
the input matrices A (row-major) and receive U, rows 9-17 receive V, rows 18-20 sigma. Dimensionless. An
ndarray, not a field, so the kernel compiles once per precision rather than once per Model.
"""

import contextlib
import math

import taichi as ti

from . import backend
from . import launch

#: gamma = cot^2(pi/8): below it the approximate half angle is used, above it the fixed pi/4 rotation.
_GAMMA = 3.0 + 2.0 * math.sqrt(2.0)
_COS_PI_4 = math.cos(math.pi / 4.0)

#: Rows of the scratch field.
ROW_U = 0
ROW_V = 9
ROW_SIGMA = 18
SCRATCH_ROWS = 21


def lane_width(precision: str) -> int:
    """Matrices per loop item: one SIMD register of them (:func:`fem.backend.cpu_vector_bits`): 16 f32 or 8 f64
    with AVX-512, 8 or 4 with 256-bit registers. A lane's bits do not depend on the width."""
    return backend.cpu_vector_bits() // (32 if precision == "f32" else 64)


def sweeps(precision: str) -> int:
    """The most Jacobi sweeps: 6 in f32, 8 in f64 (``ti.svd`` runs 5 and 8). A lane stops earlier once its S is
    diagonal to round-off (:func:`converged`).

    Measured on near-singular and rank-2 matrices (bench/svd.py families, 2^18 matrices): with 5 sweeps in f32
    the worst sigma error was 9.8e-6 |F| and the reconstruction 7.2e-4 |F|, with 6 sweeps 5.6e-7 and 2.7e-5,
    at f32 round-off like every other family; in f64, 6 sweeps left 8e-12 and 8 sweeps 1.3e-15.
    """
    return 6 if precision == "f32" else 8


def converged(precision: str) -> float:
    """The off-diagonal norm of S over its diagonal norm at which a lane stops sweeping: S's unit round-off
    (1e-7 in f32, 2e-16 in f64).

    Measured on the bench/svd.py families (2^18 matrices): the worst sigma error and reconstruction are those of
    the full sweeps to within one unit of round-off (f32 rank 2: reconstruction 3.0e-5 against 1.9e-5 |F|;
    f64 unchanged), where 4e-7 in f32 let rank-2 matrices reach 1.1e-4 and 1e-15 in f64 6.7e-13. Most lanes
    stop after 3 or 4 sweeps (numpy twin of the sweeps on the benchmark's deformation gradients: 50 % after 3,
    47 % after 4, 3 % after 5).
    """
    return 1e-7 if precision == "f32" else 2e-16


def tiny(precision: str) -> float:
    """A floor for lengths whose square is still a normal number (1e-18 in f32, 1e-150 in f64): it keeps every
    rsqrt finite, zero matrices included. Matrices with entries below about 1e-9 (f32) lose accuracy, never
    finiteness."""
    return 1e-18 if precision == "f32" else 1e-150


@ti.func
def _abs(x):
    return ti.max(x, 0.0 - x)


@ti.func
def _rsqrt(x):
    return 1.0 / ti.pow(x, 0.5)


@ti.func
def _jacobi(app, aqq, apq, apr, aqr, vp0, vp1, vp2, vq0, vq1, vq2, tiny):
    """One Jacobi rotation in the (p, q) plane of the symmetric S (r is the third index): S <- Q^T S Q,
    V <- V Q with Q = [[c, -s], [s, c]]; returns the new s_pp, s_qq, s_pq, s_pr, s_qr and columns v_p, v_q."""
    ch = 2.0 * (app - aqq)
    sh = apq
    small = _GAMMA * sh * sh < ch * ch  # the approximate half angle is good here; else the pi/4 rotation
    # (c, s) = (ch^2 - sh^2, 2 ch sh) / (ch^2 + sh^2): the double angle of the normalised half angle, with one
    # division instead of a square root and a division (measured: they were a third of the fused pass).
    ch2 = ch * ch
    sh2 = sh * sh
    w = 1.0 / ti.max(ch2 + sh2, tiny * tiny)
    c = ti.select(small, w * (ch2 - sh2), _COS_PI_4)
    s = ti.select(small, w * (2.0 * ch * sh), _COS_PI_4)
    cc = c * c
    ss = s * s
    cs = c * s
    npp = cc * app + 2.0 * cs * apq + ss * aqq
    nqq = ss * app - 2.0 * cs * apq + cc * aqq
    npq = (cc - ss) * apq - cs * (app - aqq)
    npr = c * apr + s * aqr
    nqr = c * aqr - s * apr
    return (npp, nqq, npq, npr, nqr, c * vp0 + s * vq0, c * vp1 + s * vq1, c * vp2 + s * vq2,
            c * vq0 - s * vp0, c * vq1 - s * vp1, c * vq2 - s * vp2)


@ti.func
def _converged(s00, s11, s22, s01, s02, s12, one, zero, converged: ti.template()):
    """1 in the lanes whose S is diagonal to ``converged`` (the off-diagonal's 1-norm over the diagonal's), else 0.
    1-norms, not squares, so S's entries may span the whole exponent range."""
    off = _abs(s01) + _abs(s02) + _abs(s12)
    diagonal = _abs(s00) + _abs(s11) + _abs(s22)
    return ti.select(off <= converged * diagonal, one, zero)


@ti.func
def _count(flags):
    """The sum of a lane value's entries."""
    total = 0.0
    for l in ti.static(range(flags.n)):
        total += flags[l]
    return total


@ti.func
def _qr_rotation(a1, a2, tiny):
    """(c, s) of the Givens rotation that maps (a1, a2) to (rho, 0), rho = |(a1, a2)| >= 0."""
    rho = ti.pow(a1 * a1 + a2 * a2, 0.5)
    ch = _abs(a1) + ti.max(rho, tiny)
    sh = a2
    negative = a1 < 0.0
    # tan(theta / 2) = a2 / (rho + a1); where a1 < 0 the same angle is (rho - a1) / a2 = (|a1| + rho) / a2, so
    # ch and sh trade places instead of cancelling in rho + a1.
    ch_n = ti.select(negative, sh, ch)
    sh_n = ti.select(negative, ch, sh)
    ch2 = ch_n * ch_n
    sh2 = sh_n * sh_n
    w = 1.0 / (ch2 + sh2)
    return w * (ch2 - sh2), w * (2.0 * ch_n * sh_n)


@ti.func
def _swap_negate(swap, x, y):
    """(y, -x) where ``swap``, else (x, y): a column exchange that keeps the determinant."""
    return ti.select(swap, y, x), ti.select(swap, 0.0 - x, y)


@ti.func
def signed_svd_lanes(a00, a01, a02, a10, a11, a12, a20, a21, a22, sweep_count: ti.template(),
                     tiny: ti.template(), converged: ti.template()):
    """Signed SVD of the matrices A = [[a00, a01, a02], ...], each entry a W-vector lane value (the per-lane stop
    counts the lanes, so a scalar is not one).

    Returns 21 lane values: U row-major (9), V row-major (9), sigma (3). ``sweep_count``: the most sweeps;
    ``converged``: the relative off-diagonal norm of S at which a lane stops (:func:`converged`).
    """
    # S = A^T A
    s00 = a00 * a00 + a10 * a10 + a20 * a20
    s11 = a01 * a01 + a11 * a11 + a21 * a21
    s22 = a02 * a02 + a12 * a12 + a22 * a22
    s01 = a00 * a01 + a10 * a11 + a20 * a21
    s02 = a00 * a02 + a10 * a12 + a20 * a22
    s12 = a01 * a02 + a11 * a12 + a21 * a22
    one = s00 * 0.0 + 1.0
    zero = s00 * 0.0
    v00, v01, v02 = one, zero, zero
    v10, v11, v12 = zero, one, zero
    v20, v21, v22 = zero, zero, one
    frozen = _converged(s00, s11, s22, s01, s02, s12, one, zero, converged)
    sweep = 0
    frozen_count = _count(frozen)
    while sweep < sweep_count and frozen_count < ti.static(s00.n):
        saved = (s00, s11, s22, s01, s02, s12, v00, v01, v02, v10, v11, v12, v20, v21, v22)
        s00, s11, s01, s02, s12, v00, v10, v20, v01, v11, v21 = _jacobi(
            s00, s11, s01, s02, s12, v00, v10, v20, v01, v11, v21, tiny)
        s00, s22, s02, s01, s12, v00, v10, v20, v02, v12, v22 = _jacobi(
            s00, s22, s02, s01, s12, v00, v10, v20, v02, v12, v22, tiny)
        s11, s22, s12, s01, s02, v01, v11, v21, v02, v12, v22 = _jacobi(
            s11, s22, s12, s01, s02, v01, v11, v21, v02, v12, v22, tiny)
        # A lane whose S was already diagonal to round-off keeps what it had: its bits are its own, whatever
        # its block-mates need.
        if frozen_count > 0.5:  # (a select that keeps no lane is the identity; skip it while none has stopped)
            keep = frozen > 0.5
            s00, s11 = ti.select(keep, saved[0], s00), ti.select(keep, saved[1], s11)
            s22, s01 = ti.select(keep, saved[2], s22), ti.select(keep, saved[3], s01)
            s02, s12 = ti.select(keep, saved[4], s02), ti.select(keep, saved[5], s12)
            v00, v01 = ti.select(keep, saved[6], v00), ti.select(keep, saved[7], v01)
            v02, v10 = ti.select(keep, saved[8], v02), ti.select(keep, saved[9], v10)
            v11, v12 = ti.select(keep, saved[10], v11), ti.select(keep, saved[11], v12)
            v20, v21 = ti.select(keep, saved[12], v20), ti.select(keep, saved[13], v21)
            v22 = ti.select(keep, saved[14], v22)
        frozen = ti.max(frozen, _converged(s00, s11, s22, s01, s02, s12, one, zero, converged))
        frozen_count = _count(frozen)
        sweep += 1
    # The rotations are products of unit pairs; one renormalisation keeps det V = 1 to f32 round-off.
    w0 = _rsqrt(v00 * v00 + v10 * v10 + v20 * v20)
    w1 = _rsqrt(v01 * v01 + v11 * v11 + v21 * v21)
    w2 = _rsqrt(v02 * v02 + v12 * v12 + v22 * v22)
    v00, v10, v20 = w0 * v00, w0 * v10, w0 * v20
    v01, v11, v21 = w1 * v01, w1 * v11, w1 * v21
    v02, v12, v22 = w2 * v02, w2 * v12, w2 * v22
    # B = A V, columns sorted by decreasing norm
    b00 = a00 * v00 + a01 * v10 + a02 * v20
    b10 = a10 * v00 + a11 * v10 + a12 * v20
    b20 = a20 * v00 + a21 * v10 + a22 * v20
    b01 = a00 * v01 + a01 * v11 + a02 * v21
    b11 = a10 * v01 + a11 * v11 + a12 * v21
    b21 = a20 * v01 + a21 * v11 + a22 * v21
    b02 = a00 * v02 + a01 * v12 + a02 * v22
    b12 = a10 * v02 + a11 * v12 + a12 * v22
    b22 = a20 * v02 + a21 * v12 + a22 * v22
    r0 = b00 * b00 + b10 * b10 + b20 * b20
    r1 = b01 * b01 + b11 * b11 + b21 * b21
    r2 = b02 * b02 + b12 * b12 + b22 * b22
    swap = r0 < r1
    b00, b01 = _swap_negate(swap, b00, b01)
    b10, b11 = _swap_negate(swap, b10, b11)
    b20, b21 = _swap_negate(swap, b20, b21)
    v00, v01 = _swap_negate(swap, v00, v01)
    v10, v11 = _swap_negate(swap, v10, v11)
    v20, v21 = _swap_negate(swap, v20, v21)
    r0_sorted = ti.select(swap, r1, r0)
    r1_sorted = ti.select(swap, r0, r1)
    swap = r0_sorted < r2
    b00, b02 = _swap_negate(swap, b00, b02)
    b10, b12 = _swap_negate(swap, b10, b12)
    b20, b22 = _swap_negate(swap, b20, b22)
    v00, v02 = _swap_negate(swap, v00, v02)
    v10, v12 = _swap_negate(swap, v10, v12)
    v20, v22 = _swap_negate(swap, v20, v22)
    swap = r1_sorted < ti.select(swap, r0_sorted, r2)
    b01, b02 = _swap_negate(swap, b01, b02)
    b11, b12 = _swap_negate(swap, b11, b12)
    b21, b22 = _swap_negate(swap, b21, b22)
    v01, v02 = _swap_negate(swap, v01, v02)
    v11, v12 = _swap_negate(swap, v11, v12)
    v21, v22 = _swap_negate(swap, v21, v22)
    # Givens QR, B = U R: rotations in rows (0, 1), (0, 2), (1, 2); only the entries that later rotations
    # or diag(R) read are formed (R's off-diagonal is round-off of the sweeps).
    c, s = _qr_rotation(b00, b10, tiny)
    n00 = c * b00 + s * b10
    n01 = c * b01 + s * b11
    n02 = c * b02 + s * b12
    n11 = c * b11 - s * b01
    n12 = c * b12 - s * b02
    u00, u01 = c, 0.0 - s
    u10, u11 = s, c
    c, s = _qr_rotation(n00, b20, tiny)
    sigma0 = c * n00 + s * b20
    n21 = c * b21 - s * n01
    n22 = c * b22 - s * n02
    # U <- U Q in columns (0, 2); column 2 of U was e_2
    u02, u12, u22 = 0.0 - s * u00, 0.0 - s * u10, c
    u00, u10, u20 = c * u00, c * u10, s
    c, s = _qr_rotation(n11, n21, tiny)
    sigma1 = c * n11 + s * n21
    sigma2 = c * n22 - s * n12
    # U <- U Q in columns (1, 2); U[2, 1] was 0
    return (u00, c * u01 + s * u02, c * u02 - s * u01, u10, c * u11 + s * u12, c * u12 - s * u11,
            u20, s * u22, c * u22,
            v00, v01, v02, v10, v11, v12, v20, v21, v22, sigma0, sigma1, sigma2)


@launch.kernel
def svd_lanes(svd: ti.types.ndarray(ndim=2), width: ti.template(), sweep_count: ti.template(),
              tiny: ti.template(), converged: ti.template()):
    """U, V, sigma of the matrices in rows 0-8 of ``svd`` (21, lane_count), ``width`` matrices per loop item;
    compile it with ``real_matrix_scalarize`` off (:func:`signed_svd_scratch`).

    Always a parallel loop, in every arena: the same loop serialized compiles to different code that rounds
    differently (measured: up to 3e-6 apart in f32), so a small arena, whose other loops run serially
    (``Model.serial_tets``), would not step the same bits as a large one."""
    for block in range(svd.shape[1] // width):
        base = block * width
        a = [ti.Vector([svd[r, base + l] for l in ti.static(range(width))]) for r in ti.static(range(9))]
        out = signed_svd_lanes(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], sweep_count, tiny, converged)
        for r in ti.static(range(SCRATCH_ROWS)):
            for l in ti.static(range(width)):
                svd[r, base + l] = out[r][l]


def scratch(matrix_count: int):
    """A zeroed lane scratch (ti.ndarray of the kernel precision) of shape (21, lane_count) for
    ``matrix_count`` matrices, lane_count rounded up to the lane width. The padding columns hold finite
    matrices (zero, then the U of the last call), so they decompose to finite values; nobody reads them."""
    width = lane_width(backend.config().precision)
    svd = ti.ndarray(backend.real, (SCRATCH_ROWS, -(-max(matrix_count, 1) // width) * width))
    svd.fill(0.0)
    return svd


@contextlib.contextmanager
def vector_lanes():
    """Compile the kernels launched inside with ``real_matrix_scalarize`` off, so a ``ti.Vector`` lane value
    is one LLVM vector.

    Taichi 1.7 lowers matrices to scalars unless ``real_matrix_scalarize`` is off, and that switch is
    process-wide at ``ti.init``, where it breaks other kernels (whole-vector field access). It is read when a
    kernel compiles and is part of the offline-cache key, so it is switched off only around lane launches;
    every other kernel compiles with the default.
    """
    cfg = ti.lang.impl.current_cfg()
    saved = cfg.real_matrix_scalarize
    cfg.real_matrix_scalarize = False
    try:
        yield
    finally:
        cfg.real_matrix_scalarize = saved


def signed_svd_scratch(svd) -> None:
    """In place on a :func:`scratch`: the matrices in rows 0-8 become U (rows 0-8), V (9-17), sigma (18-20)."""
    precision = backend.config().precision
    with vector_lanes():
        svd_lanes(svd, lane_width(precision), sweeps(precision), tiny(precision), converged(precision))
