"""A damping-solve-shaped workload over an arena's own connectivity, run with parallel loops (one launch per
iteration, as :func:`fem.solver_kernels.cg_iteration`) or all serially in one launch (as
:func:`fem.solver_kernels.cg_solve`), for :mod:`fem.solve_probe`.

Per iteration: a tet loop (a Green-damping-like product: F-dot = Dp B, a stress from sym(F^T F-dot), corner
forces), a vertex loop gathering the corners in incidence order with a dot product per vertex, a vertex
update, a direction update, and between them short serial loops standing for the per-chunk and per-body
sums. Arrays: tets (T, 4) i32, shape and frame (T, 3, 3), force (T, 4, 3), offsets (V + 1,), entries (4 T,),
mass (V,), p, r, ap (V, 3), terms (V,), sums (64,).
"""

import taichi as ti

from .force_kernels import store_corner_forces


@ti.func
def _iteration(tets: ti.template(), shape: ti.template(), frame: ti.template(), force: ti.template(),
               offsets: ti.template(), entries: ti.template(), mass: ti.template(), p: ti.template(),
               r: ti.template(), ap: ti.template(), terms: ti.template(), sums: ti.template(), serial: ti.template()):
    ti.loop_config(serialize=serial)
    for t in range(tets.shape[0]):
        idx = tets[t]
        B = shape[t]
        F = frame[t]
        dp = ti.Matrix.cols([p[idx[1]] - p[idx[0]], p[idx[2]] - p[idx[0]], p[idx[3]] - p[idx[0]]])
        rr = F.transpose() @ (dp @ B)
        e = 0.5 * (rr + rr.transpose())
        store_corner_forces(force, t, -(F @ (0.02 * e + 0.01 * e.trace() * ti.Matrix.identity(float, 3)))
                            @ B.transpose())
    ti.loop_config(serialize=serial)
    for i in range(mass.shape[0]):
        total = ti.Vector([0.0, 0.0, 0.0])
        for k in range(offsets[i], offsets[i + 1]):
            entry = entries[k]
            total += force[entry // 4, entry % 4]
        value = mass[i] * p[i] - 0.001 * total
        ap[i] = value
        terms[i] = p[i].dot(value)
    ti.loop_config(serialize=True)
    for c in range(sums.shape[0]):
        sums[c] = terms[c] + 1.0
    ti.loop_config(serialize=serial)
    for i in range(mass.shape[0]):
        r[i] -= 1e-6 * sums[0] * ap[i]
        terms[i] = r[i].dot(r[i]) / mass[i]
    ti.loop_config(serialize=True)
    for c in range(sums.shape[0]):
        sums[c] = terms[c] * 0.5
    ti.loop_config(serialize=serial)
    for i in range(mass.shape[0]):
        p[i] = r[i] / mass[i] + 1e-6 * sums[0] * p[i]


@ti.kernel
def iteration_parallel(tets: ti.types.ndarray(ndim=1), shape: ti.types.ndarray(ndim=1),
                       frame: ti.types.ndarray(ndim=1), force: ti.types.ndarray(ndim=2),
                       offsets: ti.types.ndarray(ndim=1), entries: ti.types.ndarray(ndim=1),
                       mass: ti.types.ndarray(ndim=1), p: ti.types.ndarray(ndim=1), r: ti.types.ndarray(ndim=1),
                       ap: ti.types.ndarray(ndim=1), terms: ti.types.ndarray(ndim=1),
                       sums: ti.types.ndarray(ndim=1)) -> ti.i32:
    """One iteration with parallel tet and vertex loops; returns 1 (read back, as a CG iteration's count)."""
    _iteration(tets, shape, frame, force, offsets, entries, mass, p, r, ap, terms, sums, False)
    return 1


@ti.kernel
def solve_serial(tets: ti.types.ndarray(ndim=1), shape: ti.types.ndarray(ndim=1), frame: ti.types.ndarray(ndim=1),
                 force: ti.types.ndarray(ndim=2), offsets: ti.types.ndarray(ndim=1),
                 entries: ti.types.ndarray(ndim=1), mass: ti.types.ndarray(ndim=1), p: ti.types.ndarray(ndim=1),
                 r: ti.types.ndarray(ndim=1), ap: ti.types.ndarray(ndim=1), terms: ti.types.ndarray(ndim=1),
                 sums: ti.types.ndarray(ndim=1), iterations: ti.i32) -> ti.i32:
    """``iterations`` iterations with every loop serial, in one launch; returns the count."""
    done = 0
    while done < iterations:
        _iteration(tets, shape, frame, force, offsets, entries, mass, p, r, ap, terms, sums, True)
        done += 1
    return done
