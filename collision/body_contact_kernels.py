"""Vertex-level contact between bodies: point location in the other body's deformed tets, depth, response.

Detection (parallel, each surface vertex writes only its own record): a spatial hash of the tets of bodies
that have a broadphase partner (cell size ``h``; integer atomics only, whose results do not depend on the
order), then for each surface vertex p of body A every tet of a candidate partner B in p's cell is tested
by its barycentric coordinates in the deformed tet. Of the tets that contain p the lowest index wins, so the
result does not depend on the order of a hash bucket. Depth and normal come from the closest boundary face of
B (deformed): q = closest point, depth = |q - p|, n = (q - p) / depth, outward of B at q (the face's normal
when p lies on it).

Response (serial in a fixed order: reproducible, and Gauss-Seidel, so contacts sharing a tet see each
other's impulses): the impulse J at the contact point acts on A's vertex as +J and on B's tet vertices as
-b_k J (barycentric weights of the same point), which conserves linear momentum (sum b_k = 1) and angular
momentum ((x_a - sum b_k x_k) x J = 0, the vertex being at that point). Velocities only: positions are not
moved, since a position projection would change the angular momentum by dt J x v_rel.
"""

import taichi as ti

from fem import launch
from .collider_kernels import closest_point_triangle


@ti.func
def _cell(p, h):
    return ti.cast(ti.floor(p / h), ti.i32)


@ti.func
def _hash(c, mask: ti.i32):
    return ((c[0] * 73856093) ^ (c[1] * 19349663) ^ (c[2] * 83492791)) & mask


@launch.kernel
def grid_count(model: ti.template(), x: ti.template(), tet_body: ti.template(), body_active: ti.template(),
               count: ti.template(), h: float, mask: ti.i32):
    for k in count:
        count[k] = 0
    for t in tet_body:
        if body_active[tet_body[t]] != 0:
            idx = model.tet_indices[t]
            lo = ti.min(ti.min(x[idx[0]], x[idx[1]]), ti.min(x[idx[2]], x[idx[3]]))
            hi = ti.max(ti.max(x[idx[0]], x[idx[1]]), ti.max(x[idx[2]], x[idx[3]]))
            c0, c1 = _cell(lo, h), _cell(hi, h)
            for i, j, k in ti.ndrange((c0[0], c1[0] + 1), (c0[1], c1[1] + 1), (c0[2], c1[2] + 1)):
                ti.atomic_add(count[_hash(ti.Vector([i, j, k]), mask)], 1)


@launch.kernel
def grid_prefix(count: ti.template(), start: ti.template(), cursor: ti.template()) -> ti.i32:
    total = 0
    ti.loop_config(serialize=True)
    for k in range(count.shape[0]):
        start[k] = total
        cursor[k] = total
        total += count[k]
    start[count.shape[0]] = total
    return total


@launch.kernel
def grid_fill(model: ti.template(), x: ti.template(), tet_body: ti.template(), body_active: ti.template(),
              cursor: ti.template(), entries: ti.template(), h: float, mask: ti.i32):
    for t in tet_body:
        if body_active[tet_body[t]] != 0:
            idx = model.tet_indices[t]
            lo = ti.min(ti.min(x[idx[0]], x[idx[1]]), ti.min(x[idx[2]], x[idx[3]]))
            hi = ti.max(ti.max(x[idx[0]], x[idx[1]]), ti.max(x[idx[2]], x[idx[3]]))
            c0, c1 = _cell(lo, h), _cell(hi, h)
            for i, j, k in ti.ndrange((c0[0], c1[0] + 1), (c0[1], c1[1] + 1), (c0[2], c1[2] + 1)):
                slot = ti.atomic_add(cursor[_hash(ti.Vector([i, j, k]), mask)], 1)
                entries[slot] = t


@ti.func
def _barycentric(model: ti.template(), x: ti.template(), t, p):
    """(b0, b1, b2, b3) of p in deformed tet t, and whether the tet is positively oriented."""
    idx = model.tet_indices[t]
    x0 = x[idx[0]]
    D = ti.Matrix.cols([x[idx[1]] - x0, x[idx[2]] - x0, x[idx[3]] - x0])
    det = D.determinant()
    b = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=float)
    if det > 0.0:
        r = D.inverse() @ (p - x0)
        b = ti.Vector([1.0 - r[0] - r[1] - r[2], r[0], r[1], r[2]], dt=float)
    return b, det > 0.0


@launch.kernel
def detect(model: ti.template(), x: ti.template(), tet_body: ti.template(), surface_vertex: ti.template(),
           surface_body: ti.template(), body_active: ti.template(), pair_mask: ti.template(),
           face: ti.template(), body_face_start: ti.template(), start: ti.template(), entries: ti.template(),
           rec_tet: ti.template(), rec_bary: ti.template(), rec_normal: ti.template(), rec_depth: ti.template(),
           h: float, mask: ti.i32, body_count: ti.i32) -> ti.i32:
    """Fill one contact record per surface vertex (rec_tet = -1: none); returns the contact count."""
    found = 0
    for s in surface_vertex:
        rec_tet[s] = -1
        a_body = surface_body[s]
        if body_active[a_body] != 0:
            p = x[surface_vertex[s]]
            bucket = _hash(_cell(p, h), mask)
            best = -1
            best_b = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=float)
            for e in range(start[bucket], start[bucket + 1]):
                t = entries[e]
                b_body = tet_body[t]
                if b_body != a_body and pair_mask[a_body * body_count + b_body] != 0 and (best < 0 or t < best):
                    b, ok = _barycentric(model, x, t, p)
                    if ok and b.min() >= 0.0:
                        best, best_b = t, b
            if best >= 0:
                b_body = tet_body[best]
                nearest = 1e30
                q_best = p
                normal = ti.Vector([0.0, 1.0, 0.0], dt=float)
                for f in range(body_face_start[b_body], body_face_start[b_body + 1]):
                    fv = face[f]
                    xa, xb, xc = x[fv[0]], x[fv[1]], x[fv[2]]
                    q = closest_point_triangle(p, xa, xb, xc)
                    d2 = (q - p).norm_sqr()
                    if d2 < nearest:
                        nearest, q_best = d2, q
                        normal = (xb - xa).cross(xc - xa).normalized()
                depth = ti.sqrt(nearest)
                if depth > 1e-12 * (1.0 + p.norm()):
                    normal = (q_best - p) / depth
                rec_tet[s] = best
                rec_bary[s] = best_b
                rec_normal[s] = normal
                rec_depth[s] = depth
                found += 1
    return found


@launch.kernel
def max_depth(rec_tet: ti.template(), rec_depth: ti.template()) -> float:
    deepest = 0.0
    for s in rec_tet:
        if rec_tet[s] >= 0:
            ti.atomic_max(deepest, rec_depth[s])
    return deepest


@launch.kernel
def respond(model: ti.template(), v: ti.template(), surface_vertex: ti.template(), rec_tet: ti.template(),
            rec_bary: ti.template(), rec_normal: ti.template(), rec_depth: ti.template(), dt: float,
            mu: float, max_push_speed: float):
    """One Gauss-Seidel sweep of contact impulses over the records, in record order (serial).

    Each contact's relative normal velocity is raised to the push-out speed min(depth / dt, max_push_speed)
    (inelastic approach, then separation); Coulomb friction with the normal impulse, sticking or sliding.
    """
    ti.loop_config(serialize=True)
    for s in range(rec_tet.shape[0]):
        t = rec_tet[s]
        if t >= 0:
            i = surface_vertex[s]
            idx = model.tet_indices[t]
            b = rec_bary[s]
            n = rec_normal[s]
            vb = b[0] * v[idx[0]] + b[1] * v[idx[1]] + b[2] * v[idx[2]] + b[3] * v[idx[3]]
            inv_mass = 1.0 / model.vertex_mass[i]
            for k in ti.static(range(4)):
                inv_mass += b[k] * b[k] / model.vertex_mass[idx[k]]
            rel = v[i] - vb
            vn = n.dot(rel)
            target = ti.min(rec_depth[s] / dt, max_push_speed)
            if vn < target:
                jn = (target - vn) / inv_mass
                vt = rel - vn * n
                speed = vt.norm()
                impulse = jn * n
                if speed > 0.0:
                    jt = ti.min(speed / inv_mass, mu * jn)
                    impulse -= (jt / speed) * vt
                v[i] += impulse / model.vertex_mass[i]
                for k in ti.static(range(4)):
                    v[idx[k]] -= (b[k] / model.vertex_mass[idx[k]]) * impulse
