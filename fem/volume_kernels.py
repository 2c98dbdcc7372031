"""Kernels of the nodal volume projection (Irving, Schroeder, Fedkiw, SIGGRAPH 2007; fem-anchors.md 2.5).

Nodal volumes V_p = 1/4 sum_{t ∋ p} V_t(x); tet gradients g_{t,a} = d V_t / d x_a are the columns of
cof(Ds) / 6 for corners 1..3 and minus their sum for corner 0. With J = d V_nodal / d x, per-vertex filters
S_a (free: I, fixed: 0, normal-constrained: I - n n^T) and lumped masses M, the system on the active rows is

    A lam = b,   A = J S M^-1 S J^T,   b_p = w_p ((J v)_p - r_p),

solved per body by preconditioned conjugate residual (A may be singular), then v <- v - S M^-1 S J^T lam.
Products with A are matrix-free: a per-tet sum of lam, a per-vertex gather of the corner gradients (no
atomics: the Model's fixed incidence order), a per-tet dot product and a per-vertex gather again. Dot products
are fixed-order sums, serial inside each reduction chunk and then over the body's chunks, so a body gives the
same bits alone or in the arena, on any thread count. The numpy twin is :mod:`fem.volume_reference`.
"""

import taichi as ti

from . import launch
from .contact_kernels import KIND_FULL, KIND_NORMAL
from .solver_kernels import chunk_sum as _chunk_sum

#: Rows whose (filtered) preconditioner falls below this fraction of the unfiltered one cannot change volume
#: (every vertex around them is held) and are left out of the solve.
RANK_CUTOFF = 1e-12


@ti.func
def _filtered(proj: ti.template(), cons: ti.template(), i, y):
    kind = proj.vertex_kind[i]
    result = y
    if kind == KIND_FULL:
        result = ti.Vector([0.0, 0.0, 0.0])
    elif kind == KIND_NORMAL:
        n = cons.normal[i]
        result = y - n.dot(y) * n
    return result


@ti.func
def _gather_scalar(model: ti.template(), tet_value: ti.template(), i):
    total = 0.0
    for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
        total += tet_value[model.vertex_incidence_entries[e] // 4]
    return total


@ti.func
def _body_sum(model: ti.template(), chunk_out: ti.template(), body):
    s = 0.0
    for c in range(model.body_chunk_start[body], model.body_chunk_start[body + 1]):
        s += chunk_out[c]
    return s


@launch.kernel
def prepare(model: ti.template(), control: ti.template(), cons: ti.template(), proj: ti.template(),
            x: ti.template(), v: ti.template(), dt: float, recovery_rate: float, correct_volume: ti.i32,
            tolerance: float, floor: float):
    """Gradients and volumes at ``x``, vertex filters, preconditioner, right-hand side and the CR start.

    Fixed vertices: pinned (``Control.vertex_pinned``), fully constrained by the solver (pins, sticking
    contacts) or carrying a target spring; normal-constrained contacts move only tangentially.
    correct_volume: 1 aims at r_p = clamp(V_rest - V, +-V_rest dt rate) / dt (position update), 0 at r = 0.
    """
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        kind = 0
        if cons.kind[i] == KIND_FULL or control.vertex_pinned[i] != 0 \
                or control.vertex_target_stiffness[i] > 0.0:
            kind = KIND_FULL
        elif cons.kind[i] == KIND_NORMAL:
            kind = KIND_NORMAL
        proj.vertex_kind[i] = kind
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        idx = model.tet_indices[t]
        x0 = x[idx[0]]
        e0, e1, e2 = x[idx[1]] - x0, x[idx[2]] - x0, x[idx[3]] - x0
        g1, g2, g3 = e1.cross(e2) / 6.0, e2.cross(e0) / 6.0, e0.cross(e1) / 6.0
        g0 = -(g1 + g2 + g3)
        proj.tet_grad[t, 0] = g0
        proj.tet_grad[t, 1] = g1
        proj.tet_grad[t, 2] = g2
        proj.tet_grad[t, 3] = g3
        proj.tet_volume[t] = e0.dot(g1)
        proj.tet_rest_volume[t] = model.tet_rest_volume[t] / control.tet_rest_stretch_inverse[t].determinant()
        divergence = 0.0
        diag = 0.0
        diag_free = 0.0
        for a in ti.static(range(4)):
            g = proj.tet_grad[t, a]
            inv_m = 1.0 / model.vertex_mass[idx[a]]
            gf = _filtered(proj, cons, idx[a], g)
            divergence += g.dot(v[idx[a]])
            diag += gf.dot(gf) * inv_m
            diag_free += g.dot(g) * inv_m
        proj.tet_divergence[t] = divergence
        proj.tet_diag[t] = diag / 16.0
        proj.tet_diag_free[t] = diag_free / 16.0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        volume = 0.25 * _gather_scalar(model, proj.tet_volume, i)
        rest = 0.25 * _gather_scalar(model, proj.tet_rest_volume, i)
        diag = _gather_scalar(model, proj.tet_diag, i)
        diag_free = _gather_scalar(model, proj.tet_diag_free, i)
        proj.vertex_volume[i] = volume
        proj.vertex_rest_volume[i] = rest
        weight = proj.vertex_weight[i]
        pinv = 0.0
        rhs = 0.0
        aux = 0.0
        if weight > 0.0 and diag > RANK_CUTOFF * diag_free:
            pinv = 1.0 / diag
            target = 0.0
            if correct_volume != 0:
                bound = rest * dt * recovery_rate
                target = ti.min(ti.max(rest - volume, -bound), bound) / dt
            rhs = weight * (0.25 * _gather_scalar(model, proj.tet_divergence, i) - target)
            aux = (rest / dt) ** 2 * pinv
        proj.vertex_pinv[i] = pinv
        proj.vertex_r[i] = rhs
        proj.vertex_z[i] = rhs * pinv
        proj.vertex_lam[i] = 0.0
        proj.vertex_p[i] = 0.0
        proj.vertex_ap[i] = 0.0
        proj.vertex_term[i] = rhs * rhs * pinv
        proj.vertex_aux[i] = aux
    ti.loop_config(serialize=model.serial_sums)
    for c in range(model.chunk_count):
        proj.chunk_a[c] = _chunk_sum(model, proj.vertex_term, c)
        proj.chunk_b[c] = _chunk_sum(model, proj.vertex_aux, c)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        # The tolerance applies to z . Az, set at the first iteration (iterate); here only the round-off floor.
        floor_threshold = floor * floor * _body_sum(model, proj.chunk_b, b)
        proj.body_threshold[b] = floor_threshold
        proj.body_rho[b] = -1.0  # not started
        proj.body_active[b] = 1 if _body_sum(model, proj.chunk_a, b) > floor_threshold else 0
        proj.body_tolerance[b] = tolerance


@ti.func
def _spread(model: ti.template(), cons: ti.template(), proj: ti.template(), q: ti.template()):
    """proj.vertex_y = S M^-1 S J^T q (two fused passes: per tet, then a gather per vertex)."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        idx = model.tet_indices[t]
        proj.tet_q[t] = 0.25 * (q[idx[0]] + q[idx[1]] + q[idx[2]] + q[idx[3]])
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        total = ti.Vector([0.0, 0.0, 0.0])
        for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_entries[e]
            total += proj.tet_q[entry // 4] * proj.tet_grad[entry // 4, entry % 4]
        proj.vertex_y[i] = _filtered(proj, cons, i, total) / model.vertex_mass[i]


@launch.kernel
def apply_z(model: ti.template(), cons: ti.template(), proj: ti.template()):
    """az = A z on the active rows of active bodies, and the chunk sums of z . az (into chunk_a)."""
    _spread(model, cons, proj, proj.vertex_z)
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        idx = model.tet_indices[t]
        s = 0.0
        for a in ti.static(range(4)):
            s += proj.tet_grad[t, a].dot(proj.vertex_y[idx[a]])
        proj.tet_q[t] = s
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        value = 0.0
        if proj.vertex_pinv[i] > 0.0:
            value = 0.25 * _gather_scalar(model, proj.tet_q, i)
        proj.vertex_az[i] = value
        proj.vertex_term[i] = proj.vertex_z[i] * value
    ti.loop_config(serialize=model.serial_sums)
    for c in range(model.chunk_count):
        proj.chunk_a[c] = _chunk_sum(model, proj.vertex_term, c)


@launch.kernel
def iterate(model: ti.template(), proj: ti.template()):
    """One conjugate-residual step per active body, after :func:`apply_z`.

    beta = (z.Az)_new / (z.Az)_old, p = z + beta p, Ap = Az + beta Ap, alpha = z.Az / (Ap . P^-1 Ap),
    lam += alpha p, r -= alpha Ap, z = P^-1 r. A body stops when z . Az fell by the tolerance (squared) from
    its first value or reached the round-off floor. z . Az is the preconditioned residual's size *in the
    range of A*: a right-hand side with a part A cannot reach (held vertices, painted weights) still stops,
    and that part never accumulates in lam.
    """
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        rho_new = _body_sum(model, proj.chunk_a, b)
        beta = 0.0
        if proj.body_active[b] != 0:
            if proj.body_rho[b] < 0.0:
                proj.body_threshold[b] = ti.max(proj.body_threshold[b],
                                                proj.body_tolerance[b] ** 2 * rho_new)
            if rho_new > proj.body_threshold[b]:
                if proj.body_rho[b] > 0.0:
                    beta = rho_new / proj.body_rho[b]
                proj.body_rho[b] = rho_new
            else:
                proj.body_active[b] = 0
        proj.body_alpha[b] = beta  # holds beta until the direction update below
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        term = 0.0
        if proj.body_active[b] != 0:
            beta = proj.body_alpha[b]
            p = proj.vertex_z[i] + beta * proj.vertex_p[i]
            ap = proj.vertex_az[i] + beta * proj.vertex_ap[i]
            proj.vertex_p[i] = p
            proj.vertex_ap[i] = ap
            term = ap * ap * proj.vertex_pinv[i]
        proj.vertex_term[i] = term
    ti.loop_config(serialize=model.serial_sums)
    for c in range(model.chunk_count):
        proj.chunk_a[c] = _chunk_sum(model, proj.vertex_term, c)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        den = _body_sum(model, proj.chunk_a, b)
        alpha = 0.0
        if proj.body_active[b] != 0:
            if den > 0.0:
                alpha = proj.body_rho[b] / den
            else:
                proj.body_active[b] = 0
        proj.body_alpha[b] = alpha
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        alpha = proj.body_alpha[model.vertex_body[i]]
        if alpha != 0.0:
            proj.vertex_lam[i] += alpha * proj.vertex_p[i]
            r = proj.vertex_r[i] - alpha * proj.vertex_ap[i]
            proj.vertex_r[i] = r
            proj.vertex_z[i] = r * proj.vertex_pinv[i]


@launch.kernel
def count_active(model: ti.template(), proj: ti.template()) -> ti.i32:
    active = 0
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        active += proj.body_active[b]  # integer sum: exact in any order
    return active


@launch.kernel
def finish(model: ti.template(), cons: ti.template(), proj: ti.template(), v: ti.template()):
    """v -= S M^-1 S J^T lam."""
    _spread(model, cons, proj, proj.vertex_lam)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        v[i] -= proj.vertex_y[i]


@launch.kernel
def nodal_volumes(model: ti.template(), control: ti.template(), proj: ti.template(), x: ti.template()):
    """proj.vertex_volume and proj.vertex_rest_volume [m^3] at positions ``x`` (diagnostics)."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        idx = model.tet_indices[t]
        x0 = x[idx[0]]
        e0, e1, e2 = x[idx[1]] - x0, x[idx[2]] - x0, x[idx[3]] - x0
        proj.tet_volume[t] = e0.dot(e1.cross(e2)) / 6.0
        proj.tet_rest_volume[t] = model.tet_rest_volume[t] / control.tet_rest_stretch_inverse[t].determinant()
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        proj.vertex_volume[i] = 0.25 * _gather_scalar(model, proj.tet_volume, i)
        proj.vertex_rest_volume[i] = 0.25 * _gather_scalar(model, proj.tet_rest_volume, i)
