"""``ti.func``s shared by the SIMD-lane force kernels (:mod:`fem.snh_lane_kernels`,
:mod:`fem.corotated_lane_kernels`): every argument and result is a lane value, a ``ti.Vector`` of W entries
standing for W tets, compiled with ``real_matrix_scalarize`` off (:func:`fem.svd_kernels.vector_lanes`).
Taichi 1.7.4 has no unary minus on such values, hence ``0.0 - x``.
"""

import taichi as ti


@ti.func
def deformation_gradient(d00, d01, d02, d10, d11, d12, d20, d21, d22, b00, b01, b02, b10, b11, b12, b20, b21,
                         b22):
    """F = Ds B (9 lane values, row-major) from the edge matrix Ds [m] and B = Dm^-1 Fp^-1 [1/m]."""
    return (d00 * b00 + d01 * b10 + d02 * b20, d00 * b01 + d01 * b11 + d02 * b21,
            d00 * b02 + d01 * b12 + d02 * b22, d10 * b00 + d11 * b10 + d12 * b20,
            d10 * b01 + d11 * b11 + d12 * b21, d10 * b02 + d11 * b12 + d12 * b22,
            d20 * b00 + d21 * b10 + d22 * b20, d20 * b01 + d21 * b11 + d22 * b21,
            d20 * b02 + d21 * b12 + d22 * b22)


@ti.func
def stress_corner_forces(p00, p01, p02, p10, p11, p12, p20, p21, p22, b00, b01, b02, b10, b11, b12, b20, b21,
                         b22):
    """The 12 corner-force components (corner 0 xyz, ..., corner 3 xyz) [N] of V0' P (row-major) [N/m^2 m^3],
    the first Piola stress times the rest volume (the lanes' parameters carry V0'): G = -V0' P B^T, corner
    j + 1 gets column j of G, corner 0 minus their sum."""
    q00 = 0.0 - p00
    q01 = 0.0 - p01
    q02 = 0.0 - p02
    q10 = 0.0 - p10
    q11 = 0.0 - p11
    q12 = 0.0 - p12
    q20 = 0.0 - p20
    q21 = 0.0 - p21
    q22 = 0.0 - p22
    g00 = q00 * b00 + q01 * b01 + q02 * b02
    g10 = q10 * b00 + q11 * b01 + q12 * b02
    g20 = q20 * b00 + q21 * b01 + q22 * b02
    g01 = q00 * b10 + q01 * b11 + q02 * b12
    g11 = q10 * b10 + q11 * b11 + q12 * b12
    g21 = q20 * b10 + q21 * b11 + q22 * b12
    g02 = q00 * b20 + q01 * b21 + q02 * b22
    g12 = q10 * b20 + q11 * b21 + q12 * b22
    g22 = q20 * b20 + q21 * b21 + q22 * b22
    return (0.0 - (g00 + g01 + g02), 0.0 - (g10 + g11 + g12), 0.0 - (g20 + g21 + g22),
            g00, g10, g20, g01, g11, g21, g02, g12, g22)


@ti.func
def store_block(force: ti.template(), base, out, width: ti.template()):
    """Corners 1-3 of the 12 corner-force lane values ``out`` of the block from slot ``base`` into ``force``,
    slot-major (:mod:`fem.lanes`: slot s's 9 values at 9 s, corner-major, xyz). Corner 0's force, minus the sum
    of the other three, is not stored: the gather forms it, with the same operations."""
    for r in ti.static(range(9)):
        for l in ti.static(range(width)):
            force[(base + l) * 9 + r] = out[r + 3][l]


@ti.func
def load_block(x: ti.template(), tets: ti.template(), shape: ti.template(), parameters: ti.template(), base,
               width: ti.template()):
    """The lane values of the ``width`` slots from ``base``, a block's first slot (layouts in :mod:`fem.lanes`:
    B and the parameters blocked, each row one whole vector): the edge matrix Ds (9, row-major) [m], B (9,
    row-major) [1/m] and the 4 parameters (the first two times V0'), 22 in all."""
    idx = [[tets[(base + l) * 4 + k] for l in ti.static(range(width))] for k in ti.static(range(4))]
    # d[i][k] = Ds_ik = x_{k+1, i} - x_{0, i}
    d = [[ti.Vector([x[idx[k + 1][l] * 3 + i] - x[idx[0][l] * 3 + i] for l in ti.static(range(width))])
          for k in ti.static(range(3))] for i in ti.static(range(3))]
    B = [ti.Vector([shape[base * 9 + r * width + l] for l in ti.static(range(width))]) for r in ti.static(range(9))]
    p = [ti.Vector([parameters[base * 4 + r * width + l] for l in ti.static(range(width))])
         for r in ti.static(range(4))]
    return (d[0][0], d[0][1], d[0][2], d[1][0], d[1][1], d[1][2], d[2][0], d[2][1], d[2][2], B[0], B[1], B[2],
            B[3], B[4], B[5], B[6], B[7], B[8], p[0], p[1], p[2], p[3])
