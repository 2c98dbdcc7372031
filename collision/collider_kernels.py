"""Kinematic collider detection for the solver's vertex constraints (taichi twins of :mod:`collision.shapes`).

A free vertex whose predicted position p = x + dt w lies closer than ``thickness`` to the collider posed at
the end of the substep becomes a normal-constrained contact (kind 2) with outward normal n, Coulomb
coefficient mu and the surface velocity v + omega x (q - c) of its closest surface point q. Its prescribed
normal velocity n.w + (thickness - phi(p)) / dt moves it to ``thickness`` outside the surface by the end of
the step (push-out, linearised at p; exact for a plane); the solver enforces it in the damping solve and
applies friction relative to the surface (:mod:`fem.contact_kernels`).

Pose and shape travel as one small float64 ndarray ``prm`` (no recompilation per collider instance, and no
vector annotation frozen at import): R row-major [0:9], c [9:12], v [12:15], omega [15:18], shape [18:24],
friction [24], thickness [25], local bounds for meshes lower [26:29], upper [29:32].
"""

import taichi as ti

from fem import launch

KIND_FREE = 0
KIND_NORMAL = 2

SHAPE_PLANE = 0
SHAPE_SPHERE = 1
SHAPE_BOX = 2
SHAPE_CAPSULE = 3
SHAPE_MESH = 4

PARAMETER_COUNT = 32


@ti.func
def _rotation(prm: ti.template()):
    return ti.Matrix([[prm[0], prm[1], prm[2]], [prm[3], prm[4], prm[5]], [prm[6], prm[7], prm[8]]], dt=float)


@ti.func
def _vec(prm: ti.template(), k):
    return ti.Vector([prm[k], prm[k + 1], prm[k + 2]], dt=float)


@ti.func
def _unit_or(v, fallback):
    n = v.norm()
    result = fallback
    if n > 0.0:
        result = v / n
    return result


@ti.func
def analytic_sdf(shape: ti.i32, prm: ti.template(), p):
    """(phi, outward unit normal) of local point p for plane, sphere, box or capsule."""
    phi = 0.0
    normal = ti.Vector([0.0, 1.0, 0.0], dt=float)
    if shape == SHAPE_PLANE:
        normal = _vec(prm, 21)
        phi = normal.dot(p - _vec(prm, 18))
    elif shape == SHAPE_SPHERE:
        phi = p.norm() - prm[18]
        normal = _unit_or(p, ti.Vector([0.0, 1.0, 0.0], dt=float))
    elif shape == SHAPE_BOX:
        h = _vec(prm, 18)
        q = ti.abs(p) - h
        qmax = ti.max(q[0], q[1], q[2])
        if qmax > 0.0:
            clamped = ti.min(ti.max(p, -h), h)
            phi = (p - clamped).norm()
            normal = _unit_or(p - clamped, ti.Vector([0.0, 1.0, 0.0], dt=float))
        else:
            phi = qmax
            axis = 0
            if q[1] >= q[0] and q[1] >= q[2]:
                axis = 1
            elif q[2] >= q[0] and q[2] >= q[1]:
                axis = 2
            normal = ti.Vector([0.0, 0.0, 0.0], dt=float)
            normal[axis] = 1.0 if p[axis] >= 0.0 else -1.0
    elif shape == SHAPE_CAPSULE:
        closest = ti.Vector([0.0, ti.min(ti.max(p[1], -prm[19]), prm[19]), 0.0], dt=float)
        d = p - closest
        phi = d.norm() - prm[18]
        normal = _unit_or(d, ti.Vector([1.0, 0.0, 0.0], dt=float))
    return phi, normal


@ti.func
def closest_point_triangle(p, a, b, c):
    """Closest point to p on triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab.dot(ap), ac.dot(ap)
    bp = p - b
    d3, d4 = ab.dot(bp), ac.dot(bp)
    cp = p - c
    d5, d6 = ab.dot(cp), ac.dot(cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    result = a
    if d1 <= 0.0 and d2 <= 0.0:
        result = a
    elif d3 >= 0.0 and d4 <= d3:
        result = b
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        result = a + d1 / (d1 - d3) * ab
    elif d6 >= 0.0 and d5 <= d6:
        result = c
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        result = a + d2 / (d2 - d6) * ac
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        result = b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    else:
        denom = 1.0 / (va + vb + vc)
        result = a + (vb * denom) * ab + (vc * denom) * ac
    return result


@ti.func
def mesh_sdf(tri: ti.template(), p):
    """(phi, outward normal) of local point p against the closed triangle mesh ``tri`` (face, corner)."""
    best = 1e30
    closest = p
    best_face = 0
    winding = 0.0
    for f in range(tri.shape[0]):
        a, b, c = tri[f, 0], tri[f, 1], tri[f, 2]
        q = closest_point_triangle(p, a, b, c)
        d2 = (p - q).norm_sqr()
        if d2 < best:
            best, closest, best_face = d2, q, f
        ra, rb, rc = a - p, b - p, c - p
        la, lb, lc = ra.norm(), rb.norm(), rc.norm()
        det = ra.dot(rb.cross(rc))
        den = la * lb * lc + ra.dot(rb) * lc + rb.dot(rc) * la + rc.dot(ra) * lb
        winding += 2.0 * ti.atan2(det, den)
    sign = 1.0
    if winding > 2.0 * 3.141592653589793:  # winding number > 1/2
        sign = -1.0
    a, b, c = tri[best_face, 0], tri[best_face, 1], tri[best_face, 2]
    face_normal = _unit_or((b - a).cross(c - a), ti.Vector([0.0, 1.0, 0.0], dt=float))
    return sign * ti.sqrt(best), _unit_or(sign * (p - closest), face_normal)


@ti.func
def _mark(cons: ti.template(), i, x, w, dt, prm: ti.template(), shape: ti.i32, phi, normal_local, p):
    R = _rotation(prm)
    c = _vec(prm, 9)
    normal = R @ normal_local
    thickness = prm[25]
    speed = 0.0
    if shape == SHAPE_PLANE:
        # Exact for a plane, and zero drift for vertices resting on it: the gap at x to the end-pose plane.
        speed = (thickness - (phi - dt * normal.dot(w))) / dt
    else:
        speed = normal.dot(w) + (thickness - phi) / dt
    q = p - phi * normal
    cons.kind[i] = KIND_NORMAL
    cons.normal[i] = normal
    cons.velocity[i] = speed * normal
    cons.friction[i] = prm[24]
    cons.surface_velocity[i] = _vec(prm, 12) + _vec(prm, 15).cross(q - c)


@launch.kernel
def analytic_detect(model: ti.template(), cons: ti.template(), x: ti.template(), w: ti.template(), dt: float, shape: ti.i32,
                    prm: ti.types.ndarray()) -> ti.i32:
    R = _rotation(prm)
    c = _vec(prm, 9)
    count = 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_FREE:
            p = x[i] + dt * w[i]
            phi, n_local = analytic_sdf(shape, prm, R.transpose() @ (p - c))
            if phi < prm[25]:
                _mark(cons, i, x[i], w[i], dt, prm, shape, phi, n_local, p)
                count += 1
    return count


@launch.kernel
def mesh_detect(model: ti.template(), cons: ti.template(), x: ti.template(), w: ti.template(), dt: float, tri: ti.template(),
                prm: ti.types.ndarray()) -> ti.i32:
    R = _rotation(prm)
    c = _vec(prm, 9)
    lower, upper = _vec(prm, 26), _vec(prm, 29)
    count = 0
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        if cons.kind[i] == KIND_FREE:
            p = x[i] + dt * w[i]
            pl = R.transpose() @ (p - c)
            # The bounds are inflated by the thickness on the host; points outside cannot touch.
            if (pl >= lower).all() and (pl <= upper).all():
                phi, n_local = mesh_sdf(tri, pl)
                if phi < prm[25]:
                    _mark(cons, i, x[i], w[i], dt, prm, SHAPE_MESH, phi, n_local, p)
                    count += 1
    return count


@launch.kernel
def analytic_query(shape: ti.i32, prm: ti.types.ndarray(), points: ti.types.ndarray(),
                   out: ti.types.ndarray()):
    """Per world point: phi, world normal, surface velocity at the closest point -> out (N, 7)."""
    R = _rotation(prm)
    c = _vec(prm, 9)
    for k in range(points.shape[0]):
        p = ti.Vector([points[k, 0], points[k, 1], points[k, 2]], dt=float)
        phi, n_local = analytic_sdf(shape, prm, R.transpose() @ (p - c))
        _store_query(prm, out, k, p, phi, R @ n_local, c)


@launch.kernel
def mesh_query(tri: ti.template(), prm: ti.types.ndarray(), points: ti.types.ndarray(),
               out: ti.types.ndarray()):
    R = _rotation(prm)
    c = _vec(prm, 9)
    for k in range(points.shape[0]):
        p = ti.Vector([points[k, 0], points[k, 1], points[k, 2]], dt=float)
        phi, n_local = mesh_sdf(tri, R.transpose() @ (p - c))
        _store_query(prm, out, k, p, phi, R @ n_local, c)


@ti.func
def _store_query(prm: ti.template(), out: ti.template(), k, p, phi, normal, c):
    vs = _vec(prm, 12) + _vec(prm, 15).cross(p - phi * normal - c)
    out[k, 0] = phi
    for d in ti.static(range(3)):
        out[k, 1 + d] = normal[d]
        out[k, 4 + d] = vs[d]
