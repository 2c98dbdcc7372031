"""Per-tet elastic and damping forces over the whole arena, and their per-vertex gather.

Irving, Teran, Fedkiw 2004, "Invertible finite elements": F = Ds B with B = Dm^-1 Fp^-1 (rest-state stretch
Fp, sec. 6), signed SVD F = U diag(sigma) V^T, P = U diag(P_hat(sigma)) V^T, and nodal forces
G = -V0' P B^T (columns -> nodes 1..3, node 0 gets minus their sum), V0' = V0 det Fp.

Damping (PhysBAM NEWMARK / FINITE_VOLUME): a stress linear in velocity, so f_d = D(x) v with D symmetric
negative semi-definite, which keeps the implicit damping solve SPD:
- "diagonal": eps_dot = sym(U^T F_dot V), P_d = U (2 beta eps_dot + alpha tr(eps_dot) I) V^T;
- "green": E_dot = sym(F^T F_dot), P_d = F (2 beta E_dot + alpha tr(E_dot) I) (zero for rigid spin);
with beta = k_R mu, alpha = k_R lam.

Forces are written per tet corner into ``tet_force`` (tet_count, 4) and summed per vertex over the fixed
incidence order of the Model (no atomics), so results are bitwise reproducible on CPU.
"""


import taichi as ti

from . import backend
from .material_kernels import energy_density, principal_stress


@ti.func
def _edge_matrix(x: ti.template(), idx):
    x0 = x[idx[0]]
    return ti.Matrix.cols([x[idx[1]] - x0, x[idx[2]] - x0, x[idx[3]] - x0])


@ti.func
def _store_corner_forces(tet_force: ti.template(), i_tet, G):
    f1 = ti.Vector([G[0, 0], G[1, 0], G[2, 0]])
    f2 = ti.Vector([G[0, 1], G[1, 1], G[2, 1]])
    f3 = ti.Vector([G[0, 2], G[1, 2], G[2, 2]])
    tet_force[i_tet, 0] = -(f1 + f2 + f3)
    tet_force[i_tet, 1] = f1
    tet_force[i_tet, 2] = f2
    tet_force[i_tet, 3] = f3


@ti.kernel
def elastic_tet_forces(model: ti.template(), control: ti.template(), x: ti.template(),
                       tet_u: ti.template(), tet_v: ti.template(), tet_force: ti.template()):
    """SVD and elastic corner forces of every tet at positions ``x``; keeps U, V where diagonal damping
    needs them."""
    for t in model.tet_indices:
        idx = model.tet_indices[t]
        B = model.tet_rest_inverse[t] @ control.tet_rest_stretch_inverse[t]
        F = _edge_matrix(x, idx) @ B
        U, S, V = ti.svd(F, backend.real)
        sigma = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])
        p_hat = principal_stress(model.tet_material_kind[t], model.tet_material_parameters[t], sigma)
        P = U @ ti.Matrix([[p_hat[0], 0.0, 0.0], [0.0, p_hat[1], 0.0], [0.0, 0.0, p_hat[2]]]) @ V.transpose()
        volume = model.tet_rest_volume[t] / control.tet_rest_stretch_inverse[t].determinant()
        if model.tet_damping[t] > 0.0 and model.tet_damping_model[t] == 0:
            tet_u[t] = U  # the diagonal damping model works in this frame; Green damping recomputes F
            tet_v[t] = V
        _store_corner_forces(tet_force, t, -volume * P @ B.transpose())


@ti.kernel
def damping_tet_forces(model: ti.template(), control: ti.template(), x: ti.template(), w: ti.template(),
                       tet_u: ti.template(), tet_v: ti.template(), tet_force: ti.template()):
    """Corner forces D(x) w of the damping stress for velocities ``w`` at positions ``x``; U, V frozen
    from the last :func:`elastic_tet_forces` call at the same ``x``."""
    for t in model.tet_indices:
        k_r = model.tet_damping[t]
        G = ti.Matrix.zero(float, 3, 3)
        if k_r > 0.0:
            idx = model.tet_indices[t]
            B = model.tet_rest_inverse[t] @ control.tet_rest_stretch_inverse[t]
            f_dot = _edge_matrix(w, idx) @ B
            beta = k_r * model.tet_lame[t][0]
            alpha = k_r * model.tet_lame[t][1]
            eye = ti.Matrix.identity(float, 3)
            P = ti.Matrix.zero(float, 3, 3)
            if model.tet_damping_model[t] == 0:
                U = tet_u[t]
                V = tet_v[t]
                r = U.transpose() @ f_dot @ V
                e = 0.5 * (r + r.transpose())
                P = U @ (2.0 * beta * e + alpha * e.trace() * eye) @ V.transpose()
            else:
                F = _edge_matrix(x, idx) @ B
                r = F.transpose() @ f_dot
                e = 0.5 * (r + r.transpose())
                P = F @ (2.0 * beta * e + alpha * e.trace() * eye)
            volume = model.tet_rest_volume[t] / control.tet_rest_stretch_inverse[t].determinant()
            G = -volume * P @ B.transpose()
        _store_corner_forces(tet_force, t, G)


@ti.kernel
def gather_vertex_forces(model: ti.template(), tet_force: ti.template(), out: ti.template()):
    """out[i] = sum of the corner forces of vertex i, in the Model's fixed incidence order."""
    for i in out:
        total = ti.Vector([0.0, 0.0, 0.0])
        for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_entries[e]
            total += tet_force[entry // 4, entry % 4]
        out[i] = total


@ti.kernel
def tet_energies(model: ti.template(), control: ti.template(), x: ti.template(), out: ti.template()):
    """Elastic energy of every tet [J] at positions ``x``."""
    for t in model.tet_indices:
        idx = model.tet_indices[t]
        B = model.tet_rest_inverse[t] @ control.tet_rest_stretch_inverse[t]
        F = _edge_matrix(x, idx) @ B
        _, S, _ = ti.svd(F, backend.real)
        sigma = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])
        volume = model.tet_rest_volume[t] / control.tet_rest_stretch_inverse[t].determinant()
        out[t] = volume * energy_density(model.tet_material_kind[t], model.tet_material_parameters[t], sigma)


@ti.kernel
def max_strain_rate(model: ti.template(), control: ti.template(), v: ti.template()) -> float:
    """max over tets of max |F_dot_ij| [1/s] (an exact max, so order-independent)."""
    result = 0.0
    for t in model.tet_indices:
        idx = model.tet_indices[t]
        B = model.tet_rest_inverse[t] @ control.tet_rest_stretch_inverse[t]
        f_dot = _edge_matrix(v, idx) @ B
        m = 0.0
        for a, b in ti.static(ti.ndrange(3, 3)):
            m = ti.max(m, ti.abs(f_dot[a, b]))
        ti.atomic_max(result, m)
    return result
