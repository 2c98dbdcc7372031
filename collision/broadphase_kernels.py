"""Per-body axis-aligned bounds of the arena's vertices.

Atomic min/max give the same result in any order (unlike float sums), so the bounds are reproducible.
"""

import taichi as ti

from fem import launch


@launch.kernel
def body_bounds(model: ti.template(), x: ti.template(), bounds: ti.template()):
    """bounds[b, 0] = lower, bounds[b, 1] = upper corner [m] of body b's vertices."""
    ti.loop_config(serialize=model.serial_sums)
    for b in range(bounds.shape[0]):
        bounds[b, 0] = ti.Vector([1e30, 1e30, 1e30], dt=float)
        bounds[b, 1] = ti.Vector([-1e30, -1e30, -1e30], dt=float)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        b = model.vertex_body[i]
        for d in ti.static(range(3)):
            ti.atomic_min(bounds[b, 0][d], x[i][d])
            ti.atomic_max(bounds[b, 1][d], x[i][d])
