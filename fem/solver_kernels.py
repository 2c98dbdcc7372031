"""Vertex-level kernels of the step: right-hand sides, the matrix-free damping CG, updates.

The damping systems (M - h D) w = rhs are block diagonal over bodies, so CG runs per body: every body has its
own alpha, beta and convergence flag, and its dot products are fixed-order sums (serial inside chunks of
at most ``REDUCTION_CHUNK`` vertices, then serial over the body's chunks). The per-vertex terms of a sum are
computed in a vertex-parallel loop into a scratch ``vertex_term`` (vertex_count,) and only their serial sum
runs per chunk: a chunk loop doing the vector work itself measured 10x slower (831 against 77 us for a
20k-vertex CG update on 2 threads). A body therefore takes the same
iterations and gives the same bits whether it is alone in the arena or with others, on any thread count.
Constrained vertices (pins, contacts: :mod:`fem.contact_kernels`) keep their prescribed velocity components;
the residual and search directions are filtered by the per-vertex projection.
"""

import taichi as ti

from .contact_kernels import KIND_FULL, KIND_NORMAL, project

@ti.func
def _apply_vertex(model: ti.template(), cons: ti.template(), tet_force: ti.template(), p: ti.template(), h,
                  i, filtered: ti.template()):
    """(M p - h D p)_i with D p gathered from ``tet_force``; filtered by vertex i's constraint if asked."""
    total = ti.Vector([0.0, 0.0, 0.0])
    for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
        entry = model.vertex_incidence_entries[e]
        total += tet_force[entry // 4, entry % 4]
    value = model.vertex_mass[i] * p[i] - h * total
    if ti.static(filtered):
        value = project(cons, i, value)
    return value


@ti.kernel
def system_apply(model: ti.template(), cons: ti.template(), tet_force: ti.template(), p: ti.template(),
                 h: float, out: ti.template(), filtered: ti.template()):
    """out = M p - h D p (D p gathered from ``tet_force``), filtered by the constraints if ``filtered``."""
    for i in out:
        out[i] = _apply_vertex(model, cons, tet_force, p, h, i, filtered)


@ti.func
def chunk_sum(model: ti.template(), vertex_term: ti.template(), c):
    """Serial sum of ``vertex_term`` over chunk c, in vertex order."""
    s = 0.0
    for i in range(model.chunk_start[c], model.chunk_end[c]):
        s += vertex_term[i]
    return s


@ti.kernel
def cg_apply_alpha(model: ti.template(), cons: ti.template(), tet_force: ti.template(), p: ti.template(),
                   h: float, ap: ti.template(), vertex_term: ti.template(), chunk_out: ti.template(),
                   body_rz: ti.template(), body_active: ti.template(), body_alpha: ti.template()):
    """Ap = S (M - h D) p and alpha = rz / (p . Ap) per body; converged bodies are skipped (alpha 0)."""
    for i in ap:
        term = 0.0
        if body_active[model.vertex_body[i]] != 0:
            value = _apply_vertex(model, cons, tet_force, p, h, i, True)
            ap[i] = value
            term = p[i].dot(value)
        vertex_term[i] = term
    for c in model.chunk_start:
        chunk_out[c] = chunk_sum(model, vertex_term, c)
    for b in body_alpha:
        pap = _body_sum(model, chunk_out, b)
        alpha = 0.0
        if body_active[b] != 0 and pap > 0.0:
            alpha = body_rz[b] / pap
        body_alpha[b] = alpha


@ti.func
def _body_sum(model: ti.template(), chunk_out: ti.template(), body):
    s = 0.0
    for c in range(model.body_chunk_start[body], model.body_chunk_start[body + 1]):
        s += chunk_out[c]
    return s


@ti.kernel
def half_step_rhs(model: ti.template(), control: ti.template(), v: ti.template(), force: ti.template(),
                  gx: float, gy: float, gz: float, h: float, rhs: ti.template()):
    """rhs = M v + h (f_elastic + M (g + a_body)), gravity g = (gx, gy, gz) [m/s^2].

    Vectors are passed as scalars on purpose: a ``ti.types.vector(3, float)`` annotation fixes its precision
    when the module is imported, so importing before ``backend.init`` would silently pass float32.
    """
    for i in rhs:
        m = model.vertex_mass[i]
        acc = ti.Vector([gx, gy, gz]) + control.body_acceleration[model.vertex_body[i]]
        rhs[i] = m * v[i] + h * (force[i] + m * acc)


@ti.kernel
def cg_start(model: ti.template(), cons: ti.template(), rhs: ti.template(), applied: ti.template(),
             r: ti.template(), z: ti.template(), p: ti.template(), tolerance: float, floor: float,
             vertex_term: ti.template(), vertex_aux: ti.template(), chunk_out: ti.template(),
             chunk_aux: ti.template(), body_rz: ti.template(),
             body_threshold: ti.template(), body_active: ti.template()) -> ti.i32:
    """r = S (rhs - A w) (``applied`` = A w for the initial guess), z = p = M^-1 r; per-body thresholds.
    Returns the number of bodies still active.

    tolerance: relative reduction of the residual (mass norm). floor: residual relative to the right-hand
    side below which round-off dominates (a few machine epsilons). The preconditioner must stay the mass:
    then every search direction's momentum sum m p equals the residual's, the residual keeps zero net force
    and torque, and the solution conserves linear and angular momentum however early CG stops (a Jacobi
    preconditioner with the damping diagonal cut the iterations by 40 % but broke momentum by 1e-7 relative).
    """
    for i in r:
        res = project(cons, i, rhs[i] - applied[i])
        zi = res / model.vertex_mass[i]
        r[i] = res
        z[i] = zi
        p[i] = zi
        vertex_term[i] = res.dot(zi)
        vertex_aux[i] = rhs[i].dot(rhs[i] / model.vertex_mass[i])
    for c in model.chunk_start:
        chunk_out[c] = chunk_sum(model, vertex_term, c)
        chunk_aux[c] = chunk_sum(model, vertex_aux, c)
    for b in body_rz:
        rz = _body_sum(model, chunk_out, b)
        # Converged when the residual (mass norm) fell by ``tolerance`` from its start, or reached the
        # round-off floor of the right-hand side; both per body.
        body_threshold[b] = ti.max(tolerance * tolerance * rz, floor * floor * _body_sum(model, chunk_aux, b))
        body_rz[b] = rz
        body_active[b] = 1 if rz > body_threshold[b] else 0
    active = 0
    for b in body_active:
        active += body_active[b]  # integer sum: exact in any order
    return active


@ti.kernel
def cg_update(model: ti.template(), p: ti.template(), ap: ti.template(), w: ti.template(), r: ti.template(),
              z: ti.template(), vertex_term: ti.template(), chunk_out: ti.template(), body_rz: ti.template(),
              body_threshold: ti.template(), body_active: ti.template(), body_alpha: ti.template()) -> ti.i32:
    """w += alpha p, r -= alpha Ap, z = M^-1 r, p = z + beta p; returns the bodies still active (on the
    CPU a launch waits for its kernel anyway, so the convergence test costs no extra launch). Bodies that
    had converged before this iteration are left as they are."""
    for i in w:
        term = 0.0
        b = model.vertex_body[i]
        if body_active[b] != 0:
            alpha = body_alpha[b]
            w[i] += alpha * p[i]
            r[i] -= alpha * ap[i]
            zi = r[i] / model.vertex_mass[i]
            z[i] = zi
            term = r[i].dot(zi)
        vertex_term[i] = term
    for c in model.chunk_start:
        chunk_out[c] = chunk_sum(model, vertex_term, c)
    for b in body_rz:
        rz_new = _body_sum(model, chunk_out, b)
        beta = 0.0
        if body_active[b] != 0:
            if body_rz[b] > 0.0:
                beta = rz_new / body_rz[b]
            body_rz[b] = rz_new
            body_active[b] = 1 if rz_new > body_threshold[b] else 0
        body_alpha[b] = beta  # reused as beta for the direction update below
    for i in p:
        b = model.vertex_body[i]
        if body_active[b] != 0:
            p[i] = z[i] + body_alpha[b] * p[i]
    active = 0
    for b in body_active:
        active += body_active[b]
    return active


@ti.kernel
def set_initial_guess(cons: ti.template(), guess: ti.template(), w: ti.template()):
    """w = guess with the constrained velocity components replaced by their prescribed values."""
    for i in w:
        value = guess[i]
        kind = cons.kind[i]
        if kind == KIND_FULL:
            value = cons.velocity[i]
        elif kind == KIND_NORMAL:
            n = cons.normal[i]
            value = value - n.dot(value) * n + cons.velocity[i]
        w[i] = value


@ti.kernel
def advance_positions(x0: ti.template(), w: ti.template(), dt: float, x_out: ti.template()):
    """x_out = x0 + dt w."""
    for i in x_out:
        x_out[i] = x0[i] + dt * w[i]


@ti.kernel
def explicit_kick(model: ti.template(), rhs: ti.template(), out: ti.template()):
    """out = M^-1 rhs: the velocity after an explicit half kick, the position solve's initial guess."""
    for i in out:
        out[i] = rhs[i] / model.vertex_mass[i]


@ti.kernel
def difference(a: ti.template(), b: ti.template(), out: ti.template()):
    """out = a - b."""
    for i in out:
        out[i] = a[i] - b[i]


@ti.kernel
def velocity_rhs(model: ti.template(), control: ti.template(), w: ti.template(), force: ti.template(),
                 tet_force: ti.template(), gx: float, gy: float, gz: float, h: float, rhs: ti.template()):
    """rhs = M w + h (f_elastic + M (g + a_body)) + h D d, with D d gathered from ``tet_force``.

    The right-hand side of the velocity update from w = v^{n+1/2}, where d = v^n - v^{n+1/2} makes the
    step's damping trapezoidal. Vectors travel as scalars for the reason given in :func:`half_step_rhs`.
    """
    for i in rhs:
        m = model.vertex_mass[i]
        acc = ti.Vector([gx, gy, gz]) + control.body_acceleration[model.vertex_body[i]]
        damping = ti.Vector([0.0, 0.0, 0.0])
        for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_entries[e]
            damping += tet_force[entry // 4, entry % 4]
        rhs[i] = m * w[i] + h * (force[i] + m * acc + damping)


@ti.func
def _finite(value):
    # Written as a comparison, not isnan/isinf: NaN fails every comparison, and the bound (1e30, finite in f32
    # too) cannot be folded away by Taichi's no-infinities fast-math flag.
    return ti.abs(value[0]) < 1e30 and ti.abs(value[1]) < 1e30 and ti.abs(value[2]) < 1e30


@ti.kernel
def count_non_finite(model: ti.template(), x: ti.template(), v: ti.template(), vertex_term: ti.template(),
                     chunk_flag: ti.template()) -> ti.i32:
    """chunk_flag[c] = 1 where chunk c holds a NaN or infinite position or velocity; returns how many."""
    for i in x:
        vertex_term[i] = 0.0 if _finite(x[i]) and _finite(v[i]) else 1.0
    total = 0
    for c in model.chunk_start:
        bad = 0
        if chunk_sum(model, vertex_term, c) > 0.0:
            bad = 1
        chunk_flag[c] = bad
        total += bad
    return total


@ti.kernel
def target_springs(control: ti.template(), x: ti.template(), v: ti.template(), dt: float):
    """Backward Euler of each vertex's target spring, split after the Newmark step (fem-anchors 2.3).

    With a = -k (x - x*) - c (v - v*) per unit mass, the change delta = v^{n+1} - v_hat solves
    delta = dt a(x_hat + dt delta, v_hat + delta) in closed form, so (x, v) <- (x_hat + dt delta,
    v_hat + delta). Without other forces this is exactly backward Euler, stable for any k, c >= 0; as k grows
    the vertex lands on its target.
    """
    for i in x:
        k = control.vertex_target_stiffness[i]
        c = control.vertex_target_damping[i]
        if control.vertex_pinned[i] == 0 and (k > 0.0 or c > 0.0):
            force = k * (x[i] - control.vertex_target_position[i]) + c * (v[i] - control.vertex_target_velocity[i])
            delta = -dt * force / (1.0 + dt * c + dt * dt * k)
            x[i] += dt * delta
            v[i] += delta
