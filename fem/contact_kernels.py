"""Per-vertex velocity constraints of one substep: pins, and unilateral contacts with Coulomb friction.

Kinds: 0 free, 1 fully prescribed velocity (pins, sticking contacts), 2 prescribed normal velocity only
(sliding contacts; the tangential velocity stays free in the damping solve). The CG works on the filtered
system S (M - h D) S (Baraff and Witkin 1998), S_i = I, 0 or I - n n^T.

Friction uses the normal constraint impulse: the normal component of A w - rhs (what the filter removed from
the residual), divided by the vertex mass, is the normal velocity change dv_n the contact supplied. If the
tangential velocity relative to the surface is at most mu dv_n the vertex sticks (static friction), else it
loses mu dv_n of it (kinetic friction). Both updates are half kicks: the position update from v^n to
v^{n+1/2}, the velocity update from v^{n+1/2} to v^{n+1}.

A contact that ended the last position update sticking and is found again is predicted to stick
(:func:`predict_sticking`): it enters the position solve held, at the surface's tangential velocity. After
the solve the whole constraint impulse c = (A w - rhs) / m of such a vertex is known, and it stays stuck if c
lies in the friction cone, |c_t| <= mu c_n (docs/decisions.md, "sticking predicted").

A held contact that leaves the cone *slips* (``contact`` 3): it is normal-constrained, its friction acts on its
own velocity after the solves (:func:`friction_position`, :func:`sliding_friction`), and it is held again only
once friction could stop it with :data:`RESTICK` of its budget to spare (docs/decisions.md, "friction through
the re-solve, slipping contacts"): the coupled solve has just found that holding it takes more than the cone
allows, and the decoupled test would hold it again in the next substep, beyond the cone, a stick-slip at the
substep's scale. After a friction re-solve, which leaves the tangential velocity of sliding and slipping
vertices free, their kinetic friction is applied again (:func:`sliding_friction`).

``contact`` per vertex: 0 none, 1 sliding, 2 sticking, 3 slipping. ``stuck``, the memory of the next
substep: 1 where the last position update ended sticking (:data:`STUCK_HELD`), 2 where it ended slipping
(:data:`STUCK_SLIPPING`).
"""

import taichi as ti

from . import launch

KIND_FREE = 0
KIND_FULL = 1
KIND_NORMAL = 2

#: A slipping contact is held again once friction could stop it with this share of its budget to spare:
#: well inside the cone, not at the edge where the decoupled and the coupled tests disagree.
RESTICK = 0.5

#: ``contact`` codes of a vertex in the current substep.
CONTACT_NONE, CONTACT_SLIDING, CONTACT_STUCK, CONTACT_SLIPPING = 0, 1, 2, 3
#: ``stuck`` codes, what the last position update ended in: predicted to stick, or slipping.
STUCK_NONE, STUCK_HELD, STUCK_SLIPPING = 0, 1, 2

#: Depth [m] above which a contact counts as pushed out of the surface in its substep (not released when its
#: impulse pulls): above the round-off of float32 positions of a few metres (their spacing is 2.4e-7 m at 3 m).
PUSH_OUT_MARGIN = 1e-5


@ti.func
def project(cons: ti.template(), i, r):
    """S_i r: the part of a residual or search direction the constraint of vertex i leaves free."""
    kind = cons.kind[i]
    result = r
    if kind == KIND_FULL:
        result = ti.Vector([0.0, 0.0, 0.0])
    elif kind == KIND_NORMAL:
        n = cons.normal[i]
        result = r - n.dot(r) * n
    return result


@launch.kernel
def load_pins(model: ti.template(), control: ti.template(), cons: ti.template()):
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        kind = KIND_FREE
        if control.vertex_pinned[i] != 0:
            kind = KIND_FULL
        cons.kind[i] = kind
        cons.velocity[i] = control.vertex_pin_velocity[i]
        cons.contact[i] = 0
        cons.impulse[i] = 0.0


@launch.kernel
def count_contacts(model: ti.template(), cons: ti.template()) -> ti.i32:
    """The vertices in contact: normal-constrained, or kept by friction (sticking or sliding; after
    :func:`friction_position`, which releases the contacts that pull)."""
    total = 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_NORMAL or cons.contact[i] != 0:
            total += 1
    return total


@ti.func
def contact_impulse(model: ti.template(), cons: ti.template(), i, applied, rhs):
    """The impulse n . (A w - rhs) / m [m/s] of the normal-constrained vertex i, from ``applied`` = (A w)_i and
    ``rhs`` = rhs_i: the constraint supplies the momentum c with A w = rhs + c, so n . c > 0 when the surface
    pushes the vertex out."""
    cons.impulse[i] = cons.normal[i].dot(applied - rhs) / model.vertex_mass[i]


@ti.func
def _tangential(cons: ti.template(), i, v):
    rel = v - cons.surface_velocity[i]
    n = cons.normal[i]
    return rel - n.dot(rel) * n


@ti.func
def _pushed_out(cons: ti.template(), i, dt):
    """Whether the normal constraint of vertex i pushes it out of the surface over the substep ``dt`` [s] by
    more than :data:`PUSH_OUT_MARGIN` (it was inside the contact thickness), relative to the surface's motion."""
    n = cons.normal[i]
    return dt * n.dot(cons.velocity[i] - cons.surface_velocity[i]) > PUSH_OUT_MARGIN


@launch.kernel
def predict_sticking(model: ti.template(), cons: ti.template()) -> ti.i32:
    """Hold the contacts predicted to stick: each normal-constrained vertex (just found by a collider) that
    ended the last position update sticking (``cons.stuck``) becomes fully constrained at the velocity a
    stick would give it, the prescribed normal velocity plus the surface's tangential velocity, with
    ``contact`` 2. Returns how many."""
    held = 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_NORMAL and cons.stuck[i] == STUCK_HELD:
            n = cons.normal[i]
            surface = cons.surface_velocity[i]
            cons.kind[i] = KIND_FULL
            cons.velocity[i] = cons.velocity[i] + surface - n.dot(surface) * n
            cons.contact[i] = 2
            held += 1
    return held


@ti.func
def held_friction(cons: ti.template(), i, applied, rhs, mass, dt):
    """The check of a contact held by :func:`predict_sticking` (vertex i, ``kind`` 1 and ``contact`` 2) after
    the position solve, from ``applied`` = (A w)_i, ``rhs`` = rhs_i and its mass [kg]: the constraint impulse
    c = (applied - rhs) / m [m/s]. It pulls (n . c < 0, not pushed out: :func:`_pushed_out`): released;
    outside the friction cone (|c_t| > mu n . c): sliding, normal-constrained again; else it stays stuck.
    Returns 1 if it was released or slides (the solve must run again), else 0. dt: the substep [s]."""
    changed = 0
    n = cons.normal[i]
    c = (applied - rhs) / mass
    c_n = n.dot(c)
    cons.impulse[i] = c_n
    if c_n < 0.0 and not _pushed_out(cons, i, dt):
        cons.kind[i] = KIND_FREE
        cons.contact[i] = 0
        changed = 1
    elif (c - c_n * n).norm() > cons.friction[i] * ti.max(c_n, 0.0):
        cons.kind[i] = KIND_NORMAL
        cons.velocity[i] = n.dot(cons.velocity[i]) * n
        cons.contact[i] = CONTACT_SLIPPING
        changed = 1
    return changed


@ti.func
def friction_position(cons: ti.template(), w: ti.template(), i, dt):
    """Coulomb friction on vertex i's v^{n+1/2} (``w``) from its impulse, if it is normal-constrained; a
    sticking vertex becomes fully constrained. A contact whose impulse pulls (n . c < 0: the body would leave
    the surface) is released instead, free in the re-solve, unless its constraint pushes it out of the surface
    (:func:`_pushed_out`; there the impulse is the push-out's, which released would become velocity). A vertex
    that ended the last position update slipping (``stuck`` 2) slips on (``contact`` 3), stopped by its own
    velocity's friction alone, unless friction could stop it with :data:`RESTICK` of its budget to spare: then
    it sticks. Returns 1 if it sticks or is released, else 0. dt: the substep [s]."""
    changed = 0
    if cons.kind[i] == KIND_NORMAL and cons.impulse[i] < 0.0 and not _pushed_out(cons, i, dt):
        cons.kind[i] = KIND_FREE
        cons.contact[i] = 0
        changed = 1
    elif cons.kind[i] == KIND_NORMAL:
        vt = _tangential(cons, i, w[i])
        speed = vt.norm()
        budget = cons.friction[i] * ti.max(cons.impulse[i], 0.0)
        if speed <= budget and cons.stuck[i] == STUCK_SLIPPING and speed > RESTICK * budget:
            w[i] -= vt
            cons.contact[i] = CONTACT_SLIPPING
        elif speed <= budget:
            w[i] -= vt
            cons.kind[i] = KIND_FULL
            cons.velocity[i] = w[i]
            cons.contact[i] = CONTACT_STUCK
            changed = 1
        else:
            w[i] -= vt * (budget / speed)
            cons.contact[i] = CONTACT_SLIPPING if cons.stuck[i] == STUCK_SLIPPING else CONTACT_SLIDING
    return changed


@ti.func
def _coulomb(cons: ti.template(), w: ti.template(), i):
    """Coulomb friction on vertex i's velocity ``w`` from its impulse: its tangential velocity relative to the
    surface stops if at most mu times the impulse, else loses that much."""
    vt = _tangential(cons, i, w[i])
    speed = vt.norm()
    budget = cons.friction[i] * ti.max(cons.impulse[i], 0.0)
    if speed <= budget:
        w[i] -= vt
    else:
        w[i] -= vt * (budget / speed)


@launch.kernel
def sliding_friction(model: ti.template(), cons: ti.template(), w: ti.template()):
    """After the friction re-solve: kinetic friction again on the v^{n+1/2} (``w``) of each sliding or
    slipping vertex (normal-constrained, ``contact`` 1 or 3) whose tangential speed relative to the surface is
    still above mu times the impulse :func:`friction_position` or :func:`held_friction` took: it loses that
    much of it, as it would have without the re-solve. One the re-solve slowed to within that budget keeps the
    re-solve's velocity (stopping it unheld made resting contacts jitter; holding it needs another solve).

    The re-solve leaves these vertices' tangential velocity free, so friction's reduction of it was only the
    re-solve's starting guess; every body of an arena re-solves when any of its vertices sticks, slides or is
    released, and a block sliding to a stop beside a body that did so in every substep went 1.88 times its
    Coulomb distance (docs/decisions.md, "friction through the re-solve, slipping contacts")."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_NORMAL and (cons.contact[i] == CONTACT_SLIDING
                                            or cons.contact[i] == CONTACT_SLIPPING):
            vt = _tangential(cons, i, w[i])
            speed = vt.norm()
            budget = cons.friction[i] * ti.max(cons.impulse[i], 0.0)
            if speed > budget:
                w[i] -= vt * (budget / speed)


@launch.kernel
def velocity_constraints(model: ti.template(), control: ti.template(), cons: ti.template()):
    """Constraints of the velocity update from the contacts of the position update.

    A sticking vertex ends the step at the surface velocity; a sliding one at the surface's normal velocity.
    """
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if control.vertex_pinned[i] == 0 and cons.contact[i] != 0:
            target = cons.surface_velocity[i]
            if cons.contact[i] == CONTACT_STUCK:
                cons.kind[i] = KIND_FULL
                cons.velocity[i] = target
            else:
                n = cons.normal[i]
                cons.kind[i] = KIND_NORMAL
                cons.velocity[i] = n.dot(target) * n


@ti.func
def friction_velocity(control: ti.template(), cons: ti.template(), v: ti.template(), i):
    """Kinetic or static friction on vertex i's v^{n+1} if it slides, from the velocity update's impulse."""
    if control.vertex_pinned[i] == 0 and cons.kind[i] == KIND_NORMAL:
        _coulomb(cons, v, i)
