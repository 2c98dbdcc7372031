"""Contact detection against a kinematic plane, for the solver's vertex constraints.

A free vertex whose predicted position x + dt w comes closer than ``thickness`` to the plane becomes a
normal-constrained contact whose prescribed normal velocity puts it exactly at ``thickness`` after the step
(push-out); the solver then enforces it in the damping solve and applies Coulomb friction
(:mod:`fem.contact_kernels`).
"""

import taichi as ti

KIND_FREE = 0
KIND_NORMAL = 2


@ti.kernel
def plane_detect(cons: ti.template(), x: ti.template(), w: ti.template(), dt: float, px: float, py: float,
                 pz: float, nx: float, ny: float, nz: float, mu: float, thickness: float) -> ti.i32:
    # Vectors travel as scalars: a vector annotation fixes its precision at import time.
    point = ti.Vector([px, py, pz])
    normal = ti.Vector([nx, ny, nz])
    count = 0
    for i in w:
        if cons.kind[i] == KIND_FREE:
            gap = normal.dot(x[i] - point)
            if gap + dt * normal.dot(w[i]) < thickness:
                cons.kind[i] = KIND_NORMAL
                cons.normal[i] = normal
                cons.velocity[i] = (thickness - gap) / dt * normal
                cons.friction[i] = mu
                cons.surface_velocity[i] = ti.Vector([0.0, 0.0, 0.0])
                count += 1
    return count
