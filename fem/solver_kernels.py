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

from . import launch
from .contact_kernels import (CONTACT_SLIPPING, CONTACT_STUCK, KIND_FULL, KIND_NORMAL, STUCK_HELD, STUCK_NONE,
                              STUCK_SLIPPING, contact_impulse, friction_position, friction_velocity, held_friction,
                              project)
from . import preconditioner as pc
from .force_kernels import damping_corner_forces, damping_pass

@ti.func
def _gathered(model: ti.template(), tet_force: ti.template(), i):
    """(D p)_i: the corner forces of vertex i in ``tet_force``, summed in the Model's incidence order."""
    total = ti.Vector([0.0, 0.0, 0.0])
    for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
        entry = model.vertex_incidence_entries[e]
        total += tet_force[entry // 4, entry % 4]
    return total


@ti.func
def _apply_vertex(model: ti.template(), cons: ti.template(), tet_force: ti.template(), p: ti.template(), h,
                  i, filtered: ti.template()):
    """(M p - h D p)_i with D p gathered from ``tet_force``; filtered by vertex i's constraint if asked."""
    value = model.vertex_mass[i] * p[i] - h * _gathered(model, tet_force, i)
    if ti.static(filtered):
        value = project(cons, i, value)
    return value


@launch.kernel
def position_friction(model: ti.template(), control: ti.template(), cons: ti.template(), cg: ti.template(),
                      h: float) -> ti.i32:
    """After the position solve in contact, in one launch: (M - h D) w of the solution cg.w (the damping frames
    of the last elastic pass), each normal-constrained vertex's impulse from it and cg.rhs, and Coulomb
    friction on cg.w (:func:`fem.contact_kernels.friction_position`, which releases the contacts that pull).
    The contacts held by :func:`fem.contact_kernels.predict_sticking` are checked against the friction cone
    (:func:`fem.contact_kernels.held_friction`). Returns the vertices that stick, were released or slide
    after being held."""
    damping_pass(model, control, cg.w, cg.tet_u, cg.tet_v, cg.tet_force)
    changed = 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_NORMAL:
            contact_impulse(model, cons, i, _apply_vertex(model, cons, cg.tet_force, cg.w, h, i, False), cg.rhs[i])
            changed += friction_position(cons, cg.w, i, 2.0 * h)
        elif cons.kind[i] == KIND_FULL and cons.contact[i] == CONTACT_STUCK:
            changed += held_friction(cons, i, _apply_vertex(model, cons, cg.tet_force, cg.w, h, i, False),
                                     cg.rhs[i], model.vertex_mass[i], 2.0 * h)
    return changed


@launch.kernel
def velocity_friction(model: ti.template(), control: ti.template(), cons: ti.template(), cg: ti.template(),
                      h: float):
    """After the velocity solve in contact, in one launch: each normal-constrained vertex's impulse from
    (M - h D) w of the solution cg.w (v^{n+1}) and cg.rhs, then friction on cg.w
    (:func:`fem.contact_kernels.friction_velocity`; a vertex's friction changes only its own w, after its
    impulse is taken)."""
    damping_pass(model, control, cg.w, cg.tet_u, cg.tet_v, cg.tet_force)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_NORMAL:
            contact_impulse(model, cons, i, _apply_vertex(model, cons, cg.tet_force, cg.w, h, i, False), cg.rhs[i])
            friction_velocity(control, cons, cg.w, i)


@ti.func
def chunk_sum(model: ti.template(), vertex_term: ti.template(), c):
    """Serial sum of ``vertex_term`` over chunk c, in vertex order."""
    s = 0.0
    for i in range(model.chunk_start[c], model.chunk_end[c]):
        s += vertex_term[i]
    return s


@launch.kernel
def half_step_rhs(model: ti.template(), control: ti.template(), v: ti.template(), force: ti.template(),
                  gx: float, gy: float, gz: float, h: float, cg: ti.template()):
    """cg.rhs = M v + h (f_elastic + M (g + a_body)), gravity g = (gx, gy, gz) [m/s^2], and the position
    solve's initial guess cg.w = M^-1 rhs, the explicit half kick.

    Vectors are passed as scalars on purpose: a ``ti.types.vector(3, float)`` annotation fixes its precision
    when the module is imported, so importing before ``backend.init`` would silently pass float32.
    """
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        m = model.vertex_mass[i]
        acc = ti.Vector([gx, gy, gz]) + control.body_acceleration[model.vertex_body[i]]
        rhs = m * v[i] + h * (force[i] + m * acc)
        cg.rhs[i] = rhs
        cg.w[i] = rhs / m


@ti.func
def _vector_sums(model: ti.template(), terms: ti.template(), chunk_out: ti.template()):
    """chunk_out[c] = the fixed-order sum of the vector ``terms`` over chunk c, for every chunk."""
    ti.loop_config(serialize=model.serial_sums)
    for c in range(model.chunk_count):
        s = ti.Vector.zero(float, ti.static(terms.n))
        for i in range(model.chunk_start[c], model.chunk_end[c]):
            s += terms[i]
        chunk_out[c] = s


@ti.func
def _body_vector_sum(model: ti.template(), chunk_out: ti.template(), body):
    """The sum of the chunk sums ``chunk_out`` (of :func:`_vector_sums`) over ``body``'s chunks, in order."""
    s = ti.Vector.zero(float, ti.static(chunk_out.n))
    for c in range(model.body_chunk_start[body], model.body_chunk_start[body + 1]):
        s += chunk_out[c]
    return s


@ti.func
def _tail(v, start: ti.template()):
    """The 6 entries of the vector ``v`` from ``start``."""
    return ti.Vector([v[start + k] for k in ti.static(range(6))])


@ti.func
def _preconditioned_terms(model: ti.template(), cg: ti.template(), x: ti.template(), i, b):
    """y_i = J_i (r_i - m_i T_i a) of :mod:`fem.preconditioner` into cg.z, with a = cg.body_rigid_motion[b]
    and J_i from cg.jacobi, and the terms of its sums into cg.vertex_terms: (r . y, T_i^T m_i y_i)."""
    rho = x[i] - cg.body_center[b]
    m = model.vertex_mass[i]
    y = cg.jacobi[i] * (cg.r[i] - m * pc.rigid_motion(cg.body_rigid_motion[b], rho))
    cg.z[i] = y
    t = pc.rigid_terms(rho, m * y)
    cg.vertex_terms[i] = ti.Vector([cg.r[i].dot(y), t[0], t[1], t[2], t[3], t[4], t[5]])


@ti.func
def _finish_preconditioner(model: ti.template(), cg: ti.template(), b):
    """For body b after the sums of :func:`_preconditioned_terms`: r . z, and cg.body_rigid_motion[b] becomes
    the a - b of z = y + T (a - b)."""
    s = _body_vector_sum(model, cg.chunk_terms, b)
    a = cg.body_rigid_motion[b]
    correction = a - pc.gram_solve(model.body_mass[b], cg.body_inertia_inverse[b], _tail(s, 1))
    cg.body_rigid_motion[b] = correction
    return s[0] + cg.body_rigid_residual[b].dot(correction)


@ti.func
def _preconditioned(model: ti.template(), cons: ti.template(), cg: ti.template(), x: ti.template(), i, b):
    """z_i = S_i (y_i + T_i (a - b)) (:func:`_finish_preconditioner`)."""
    rho = x[i] - cg.body_center[b]
    return project(cons, i, cg.z[i] + pc.rigid_motion(cg.body_rigid_motion[b], rho))


@ti.func
def _cg_start(model: ti.template(), control: ti.template(), cons: ti.template(), guess: ti.template(),
              x: ti.template(), cg: ti.template(), h, tolerance, floor, share: ti.template(), warm: ti.template()):
    """w = the initial guess with the constraints' prescribed components, r = S (rhs - A w), z = p = S P^-1 r
    with the preconditioner of :mod:`fem.preconditioner` at the positions ``x`` of the last elastic pass;
    per-body thresholds. Returns the number of bodies still active. ``cg`` is the solver's
    :class:`fem.solver.DampingScratch`.

    tolerance: relative reduction of the residual (preconditioned norm, r . z). floor: residual relative to
    the right-hand side (mass norm) below which round-off dominates (a few machine epsilons). The
    preconditioner keeps each body's rigid modes on the mass, so a residual with no net force or torque keeps
    none, and the solution conserves the linear and angular momentum the constraints and the damping leave
    free however early CG stops.

    Without ``warm`` (a contact's re-solve): the guess is ``guess``, and the threshold is ``tolerance`` times
    the residual the guess leaves. With ``warm`` (a substep's first position or velocity solve): ``guess``
    is the explicit kick M^-1 rhs, and the guess taken is the kick plus ``share``, the damping's share of the
    same solve in the last substep (w - M^-1 rhs at its end; zero for a cold start), less its rigid motion
    (its mass-weighted translation and rotation about the body's centre at ``x``), so the residual keeps no
    net force or torque and the momenta stay exact. The threshold is then ``tolerance`` times the damping
    impulse h D w of the guess, in the diagonal's norm (sum J_i |S h (D w)_i|^2): for the kick that is the
    residual the kick leaves, for a free body r . z to round-off (the deflation adds nothing to a residual
    without net force or torque), so a cold start stops where it did before; for a warm guess it is nearer
    the solution's impulse, which damping makes smaller than the kick's, so a warm start also stops nearer
    the solution (docs/decisions.md, "warm-started damping solves").
    """
    # The right-hand side's mass norm and each body's centre of mass.
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        m = model.vertex_mass[i]
        mx = m * x[i]
        cg.vertex_terms[i] = ti.Vector([cg.rhs[i].dot(cg.rhs[i] / m), mx[0], mx[1], mx[2], 0.0, 0.0, 0.0])
        if ti.static(not warm):
            cg.w[i] = _constrained(cons, i, guess[i])
    _vector_sums(model, cg.vertex_terms, cg.chunk_terms)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        s = _body_vector_sum(model, cg.chunk_terms, b)
        cg.body_center[b] = ti.Vector([s[1], s[2], s[3]]) / model.body_mass[b]
        cg.body_threshold[b] = floor * floor * s[0]
    # The inertia tensor about the centre, and the rigid-mode components T^T M s of the share.
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        rho = x[i] - cg.body_center[model.vertex_body[i]]
        m = model.vertex_mass[i]
        t = ti.Vector.zero(float, 6)
        if ti.static(warm):
            t = pc.rigid_terms(rho, m * share[i])
        cg.vertex_gram_terms[i] = ti.Vector([m * (rho[1] * rho[1] + rho[2] * rho[2]),
                                             m * (rho[0] * rho[0] + rho[2] * rho[2]),
                                             m * (rho[0] * rho[0] + rho[1] * rho[1]),
                                             -m * rho[0] * rho[1], -m * rho[0] * rho[2], -m * rho[1] * rho[2],
                                             t[0], t[1], t[2], t[3], t[4], t[5]])
    _vector_sums(model, cg.vertex_gram_terms, cg.chunk_gram_terms)
    # The sums over each body's chunks and the inverse are separate loops: with the inverse in the summing
    # loop, fast math (now off, fem.backend.init) compiled the pair differently per arena and per loop flags
    # (a body's f32 bits came to depend on what shared its arena, and serial and parallel loops differed in
    # f64; docs/decisions.md). Split, they passed under fast math on two of the three machines tried.
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        cg.body_gram[b] = _body_vector_sum(model, cg.chunk_gram_terms, b)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        s = cg.body_gram[b]
        inertia = ti.Matrix([[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]])
        cg.body_inertia_inverse[b] = inertia.inverse()
        # the share's rigid motion G^-1 T^T M s (zero without a warm start)
        cg.body_rigid_motion[b] = pc.gram_solve(model.body_mass[b], cg.body_inertia_inverse[b], _tail(s, 6))
    if ti.static(warm):
        ti.loop_config(serialize=model.serial_vertices)
        for i in range(model.vertex_count):
            b = model.vertex_body[i]
            a = cg.body_rigid_motion[b]
            start = guess[i]
            # A body collapsed to a point or a line has a singular inertia tensor, so its share's rigid motion
            # is not finite: it starts cold (its rotations about the collapse then move no vertex anyway).
            if _finite(ti.Vector([a[0], a[1], a[2]])) and _finite(ti.Vector([a[3], a[4], a[5]])):
                start += share[i] - pc.rigid_motion(a, x[i] - cg.body_center[b])
            cg.w[i] = _constrained(cons, i, start)
    damping_pass(model, control, cg.w, cg.tet_u, cg.tet_v, cg.tet_force)
    # r, T^T r, and for a warm start the damping impulse's norm.
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        damping = _gathered(model, cg.tet_force, i)
        r = project(cons, i, cg.rhs[i] - project(cons, i, model.vertex_mass[i] * cg.w[i] - h * damping))
        cg.r[i] = r
        j = pc.jacobi(model, i, h)
        cg.jacobi[i] = j
        impulse = 0.0
        if ti.static(warm):
            si = project(cons, i, h * damping)
            impulse = j * si.dot(si)
        t = pc.rigid_terms(x[i] - cg.body_center[b], r)
        cg.vertex_terms[i] = ti.Vector([impulse, t[0], t[1], t[2], t[3], t[4], t[5]])
    _vector_sums(model, cg.vertex_terms, cg.chunk_terms)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        s = _body_vector_sum(model, cg.chunk_terms, b)
        if ti.static(warm):
            cg.body_threshold[b] = ti.max(tolerance * tolerance * s[0], cg.body_threshold[b])
        residual = _tail(s, 1)
        cg.body_rigid_residual[b] = residual
        cg.body_rigid_motion[b] = pc.gram_solve(model.body_mass[b], cg.body_inertia_inverse[b], residual)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        _preconditioned_terms(model, cg, x, i, model.vertex_body[i])
    _vector_sums(model, cg.vertex_terms, cg.chunk_terms)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        rz = _finish_preconditioner(model, cg, b)
        # Converged when the residual fell by ``tolerance`` from its start (from the guess's damping impulse
        # for a warm start), or reached the round-off floor of the right-hand side; both per body.
        threshold = cg.body_threshold[b]
        if ti.static(not warm):
            threshold = ti.max(tolerance * tolerance * rz, threshold)
        cg.body_threshold[b] = threshold
        cg.body_rz[b] = rz
        cg.body_active[b] = 1 if rz > threshold else 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        zi = _preconditioned(model, cons, cg, x, i, b)
        cg.z[i] = zi
        cg.p[i] = zi
    active = 0
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        active += cg.body_active[b]  # integer sum: exact in any order
    return active


@ti.func
def _keep_share(model: ti.template(), cg: ti.template(), share: ti.template()):
    """share = w - M^-1 rhs: the damping's share of the solve just ended, for the next substep's warm start."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        share[i] = cg.w[i] - cg.rhs[i] / model.vertex_mass[i]


@launch.kernel
def keep_share(model: ti.template(), cg: ti.template(), share: ti.template()):
    """:func:`_keep_share` in its own launch (after a solve of a launch per iteration)."""
    _keep_share(model, cg, share)


@launch.kernel
def cg_begin(model: ti.template(), control: ti.template(), cons: ti.template(), guess: ti.template(),
             x: ti.template(), cg: ti.template(), h: float, tolerance: float, floor: float, share: ti.template(),
             warm: ti.template()) -> ti.i32:
    """The start of a damping solve (:func:`_cg_start`) in one launch; returns the bodies active."""
    return _cg_start(model, control, cons, guess, x, cg, h, tolerance, floor, share, warm)


@ti.func
def _cg_iteration(model: ti.template(), control: ti.template(), cons: ti.template(), x: ti.template(),
                  cg: ti.template(), h):
    """One preconditioned CG iteration of every active body; returns the bodies still active.

    q = S (M - h D(x)) p (the damping product of the active bodies' tets, then the gather), alpha = rz /
    (p . q); w += alpha p, r -= alpha q (and T^T r -= alpha T^T q), z = S P^-1 r (:mod:`fem.preconditioner`),
    beta = rz_new / rz, p = z + beta p. Bodies that had converged before this iteration are left as they are
    (a converged body's search direction no longer moves, so its corner forces are not computed).
    """
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if cg.body_active[model.tet_body[t]] != 0:
            damping_corner_forces(model, control, cg.p, cg.tet_u, cg.tet_v, cg.tet_force, t)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        terms = ti.Vector.zero(float, 7)
        if cg.body_active[b] != 0:
            value = _apply_vertex(model, cons, cg.tet_force, cg.p, h, i, True)
            cg.ap[i] = value
            t = pc.rigid_terms(x[i] - cg.body_center[b], value)
            terms = ti.Vector([cg.p[i].dot(value), t[0], t[1], t[2], t[3], t[4], t[5]])
        cg.vertex_terms[i] = terms
    _vector_sums(model, cg.vertex_terms, cg.chunk_terms)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        s = _body_vector_sum(model, cg.chunk_terms, b)
        alpha = 0.0
        if cg.body_active[b] != 0:
            if s[0] > 0.0:
                alpha = cg.body_rz[b] / s[0]
            residual = cg.body_rigid_residual[b] - alpha * _tail(s, 1)
            cg.body_rigid_residual[b] = residual
            cg.body_rigid_motion[b] = pc.gram_solve(model.body_mass[b], cg.body_inertia_inverse[b], residual)
        cg.body_alpha[b] = alpha
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        if cg.body_active[b] != 0:
            alpha = cg.body_alpha[b]
            cg.w[i] += alpha * cg.p[i]
            cg.r[i] -= alpha * cg.ap[i]
            _preconditioned_terms(model, cg, x, i, b)
        else:
            cg.vertex_terms[i] = ti.Vector.zero(float, 7)
    _vector_sums(model, cg.vertex_terms, cg.chunk_terms)
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        beta = 0.0
        if cg.body_active[b] != 0:
            rz_new = _finish_preconditioner(model, cg, b)
            if cg.body_rz[b] > 0.0:
                beta = rz_new / cg.body_rz[b]
            cg.body_rz[b] = rz_new
            cg.body_active[b] = 1 if rz_new > cg.body_threshold[b] else 0
        cg.body_alpha[b] = beta  # reused as beta for the direction update below
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        if cg.body_active[b] != 0:
            cg.p[i] = _preconditioned(model, cons, cg, x, i, b) + cg.body_alpha[b] * cg.p[i]
    active = 0
    ti.loop_config(serialize=model.serial_sums)
    for b in range(model.body_count):
        active += cg.body_active[b]
    return active


@launch.kernel
def cg_iteration(model: ti.template(), control: ti.template(), cons: ti.template(), x: ti.template(),
                 cg: ti.template(), h: float) -> ti.i32:
    """One CG iteration (:func:`_cg_iteration`) in one launch; returns the bodies still active."""
    return _cg_iteration(model, control, cons, x, cg, h)


@launch.kernel
def cg_solve(model: ti.template(), control: ti.template(), cons: ti.template(), guess: ti.template(),
             x: ti.template(), cg: ti.template(), h: float, tolerance: float, floor: float,
             max_iterations: ti.i32, share: ti.template(), warm: ti.template()) -> ti.i32:
    """A whole damping solve in one launch, for an arena whose loops all run serially (every loop nested in
    the ``while`` is serial): the same iterations and bits as :func:`cg_begin`, then :func:`cg_iteration`
    until no body is active, then with ``warm`` :func:`keep_share`. Returns the iterations taken
    (``max_iterations`` if some body did not converge)."""
    active = _cg_start(model, control, cons, guess, x, cg, h, tolerance, floor, share, warm)
    iteration = 0
    while active > 0 and iteration < max_iterations:
        active = _cg_iteration(model, control, cons, x, cg, h)
        iteration += 1
    if ti.static(warm):
        _keep_share(model, cg, share)
    return iteration


@ti.func
def _constrained(cons: ti.template(), i, value):
    """``value`` of vertex i with its constrained velocity components replaced by their prescribed values."""
    kind = cons.kind[i]
    result = value
    if kind == KIND_FULL:
        result = cons.velocity[i]
    elif kind == KIND_NORMAL:
        n = cons.normal[i]
        result = value - n.dot(value) * n + cons.velocity[i]
    return result


@launch.kernel
def advance_positions(model: ti.template(), cons: ti.template(), x0: ti.template(), w: ti.template(), dt: float,
                      x_out: ti.template()):
    """x_out = x0 + dt w, and each vertex's ``cons.stuck``: whether it ends this position update sticking (the
    next substep's prediction, :func:`fem.contact_kernels.predict_sticking`) or slipping."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        x_out[i] = x0[i] + dt * w[i]
        stuck = STUCK_NONE
        if cons.contact[i] == CONTACT_STUCK:
            stuck = STUCK_HELD
        elif cons.contact[i] == CONTACT_SLIPPING:
            stuck = STUCK_SLIPPING
        cons.stuck[i] = stuck


@launch.kernel
def velocity_rhs(model: ti.template(), control: ti.template(), v: ti.template(), force: ti.template(),
                 gx: float, gy: float, gz: float, h: float, cg: ti.template()):
    """cg.rhs = M w + h (f_elastic + M (g + a_body)) + h D(x) d for w = cg.w = v^{n+1/2} and d = v - w, and
    the velocity solve's initial guess cg.w = M^-1 rhs (the explicit half kick); cg.p holds d after.

    The right-hand side of the velocity update from v^{n+1/2}, where d = v^n - v^{n+1/2} makes the step's
    damping trapezoidal; D(x) d goes through cg.tet_force with the frames of the last elastic pass, at x.
    Vectors travel as scalars for the reason given in :func:`half_step_rhs`.
    """
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        cg.p[i] = v[i] - cg.w[i]
    damping_pass(model, control, cg.p, cg.tet_u, cg.tet_v, cg.tet_force)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        m = model.vertex_mass[i]
        acc = ti.Vector([gx, gy, gz]) + control.body_acceleration[model.vertex_body[i]]
        damping = ti.Vector([0.0, 0.0, 0.0])
        for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_entries[e]
            damping += cg.tet_force[entry // 4, entry % 4]
        rhs = m * cg.w[i] + h * (force[i] + m * acc + damping)
        cg.rhs[i] = rhs
        cg.w[i] = rhs / m


@ti.func
def _finite(value):
    # Written as a comparison, not isnan/isinf: NaN fails every comparison, and the bound (1e30, finite in f32
    # too) could not be folded away by a no-infinities fast-math flag were fast math switched back on.
    return ti.abs(value[0]) < 1e30 and ti.abs(value[1]) < 1e30 and ti.abs(value[2]) < 1e30


@ti.func
def _flag_chunks(model: ti.template(), vertex_term: ti.template(), chunk_flag: ti.template()):
    """chunk_flag[c] = 1 where chunk c has a vertex_term above zero; returns how many."""
    total = 0
    ti.loop_config(serialize=model.serial_sums)
    for c in range(model.chunk_count):
        bad = 0
        if chunk_sum(model, vertex_term, c) > 0.0:
            bad = 1
        chunk_flag[c] = bad
        total += bad
    return total


@launch.kernel
def count_non_finite(model: ti.template(), x: ti.template(), v: ti.template(), vertex_term: ti.template(),
                     chunk_flag: ti.template()) -> ti.i32:
    """chunk_flag[c] = 1 where chunk c holds a NaN or infinite position or velocity; returns how many."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        vertex_term[i] = 0.0 if _finite(x[i]) and _finite(v[i]) else 1.0
    return _flag_chunks(model, vertex_term, chunk_flag)


@launch.kernel
def finish_step(model: ti.template(), control: ti.template(), x_new: ti.template(), w: ti.template(),
                x: ti.template(), v: ti.template(), dt: float, springs: ti.template(), vertex_term: ti.template(),
                chunk_flag: ti.template()) -> ti.i32:
    """The end of a step in one launch: (x, v) = (``x_new``, ``w``), then, with ``springs``, each vertex's
    target spring (:func:`target_springs`), then :func:`count_non_finite` of the result (its return value
    and ``chunk_flag``)."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        xi = x_new[i]
        vi = w[i]
        if ti.static(springs):
            xi, vi = _target_spring(model, control, i, xi, vi, dt)
        x[i] = xi
        v[i] = vi
        vertex_term[i] = 0.0 if _finite(xi) and _finite(vi) else 1.0
    return _flag_chunks(model, vertex_term, chunk_flag)


@ti.func
def _target_spring(model: ti.template(), control: ti.template(), i, x, v, dt):
    """(x, v) of vertex i after its target spring (:func:`target_springs`)."""
    k = control.vertex_target_stiffness[i]
    c = control.vertex_target_damping[i]
    x_out, v_out = x, v
    if control.vertex_pinned[i] == 0 and (k > 0.0 or c > 0.0):
        force = k * (x - control.vertex_target_position[i]) + c * (v - control.vertex_target_velocity[i])
        delta = -dt * force / (1.0 + dt * c + dt * dt * k)
        x_out = x + dt * delta
        v_out = v + delta
    return x_out, v_out


@launch.kernel
def target_springs(model: ti.template(), control: ti.template(), x: ti.template(), v: ti.template(), dt: float):
    """Backward Euler of each vertex's target spring, split after the Newmark step (fem-anchors 2.3).

    With a = -k (x - x*) - c (v - v*) per unit mass, the change delta = v^{n+1} - v_hat solves
    delta = dt a(x_hat + dt delta, v_hat + delta) in closed form, so (x, v) <- (x_hat + dt delta,
    v_hat + delta). Without other forces this is exactly backward Euler, stable for any k, c >= 0; as k grows
    the vertex lands on its target.
    """
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        x[i], v[i] = _target_spring(model, control, i, x[i], v[i], dt)
