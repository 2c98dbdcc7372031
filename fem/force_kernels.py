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

The per-tet constants that depend only on the Model and the rest state, B, V0' and the damping coefficients
(2 beta V0', alpha V0'), are kept on the Control (:func:`tet_constants`, run whenever the rest stretch is
set), so the passes of a substep (two elastic, a dozen or more damping products) read 44 bytes per tet of
them instead of recomputing them from 92.

The SVD is ``ti.svd`` per tet, or on the CPU by default (``backend.init(svd=...)``) the SIMD-lane SVD of
:mod:`fem.svd_kernels`: fused with the stresses for the corotated tets without diagonal damping
(:mod:`fem.lanes`), in its own pass over a per-tet scratch for the tets with diagonal damping and for the
energies; all follow :func:`fem.svd.signed_svd`. A tet that needs no SVD (``Model.tet_needs_svd`` 0: a
neo-Hookean kind 2 or 3 without diagonal damping) takes a pass from I_C and J instead, in every arena:
F, P = a F + b cof(F), corner forces (on lanes for kind 2 on the CPU). Each pass runs only if some tet takes
it, and writes only those tets.
"""


import numpy as np
import taichi as ti

from . import backend
from . import launch
from . import lanes as lk
from . import svd_kernels as sv
from .material_kernels import (energy_density, invariant_energy_density, invariant_stress_coefficients,
                               principal_stress)


@ti.func
def _edge_matrix(x: ti.template(), idx):
    x0 = x[idx[0]]
    return ti.Matrix.cols([x[idx[1]] - x0, x[idx[2]] - x0, x[idx[3]] - x0])


@ti.func
def store_corner_forces(tet_force: ti.template(), i_tet, G):
    f1 = ti.Vector([G[0, 0], G[1, 0], G[2, 0]])
    f2 = ti.Vector([G[0, 1], G[1, 1], G[2, 1]])
    f3 = ti.Vector([G[0, 2], G[1, 2], G[2, 2]])
    tet_force[i_tet, 0] = -(f1 + f2 + f3)
    tet_force[i_tet, 1] = f1
    tet_force[i_tet, 2] = f2
    tet_force[i_tet, 3] = f3


@ti.func
def _shape_matrix(model: ti.template(), control: ti.template(), t):
    """B = Dm^-1 Fp^-1 of tet t, so F = Ds B (kept on the Control by :func:`tet_constants`)."""
    return control.tet_shape[t]


@launch.kernel
def tet_constants(model: ti.template(), control: ti.template(), stretch_inverse: ti.types.ndarray(ndim=3),
                  tet_slot: ti.types.ndarray(ndim=1), model_parameters: ti.types.ndarray(ndim=1),
                  lane_shape: ti.types.ndarray(ndim=1), lane_parameters: ti.types.ndarray(ndim=1),
                  upload: ti.template(), lanes: ti.template()):
    """The Control's per-tet constants from its rest stretch Fp^-1: ``tet_shape`` B = Dm^-1 Fp^-1 (3, 3),
    ``tet_volume`` V0' = V0 det Fp [m^3] and ``tet_damping_coefficients`` (2 k_R mu V0', k_R lam V0') [N s/m^2 m^3],
    zero where a tet has no damping. In the same loop, one launch:

    - ``upload``: Fp^-1 is first read from ``stretch_inverse`` (tet_count, 3, 3) and stored in the Control's
      ``tet_rest_stretch_inverse``; else it is read from there (``stretch_inverse`` is then any stand-in);
    - ``lanes``: B of each lane tet is also written to the lane array ``lane_shape``, and the first two of
      the Model's lane parameters ``model_parameters`` times V0' to ``lane_parameters`` (both blocked), at its
      slot ``tet_slot[t]`` (-1 for tets without one; :mod:`fem.lanes`)."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        fp_inverse = control.tet_rest_stretch_inverse[t]
        if ti.static(upload):
            fp_inverse = ti.Matrix([[stretch_inverse[t, r, c] for c in ti.static(range(3))]
                                    for r in ti.static(range(3))])
            control.tet_rest_stretch_inverse[t] = fp_inverse
        volume = model.tet_rest_volume[t] / fp_inverse.determinant()
        B = model.tet_rest_inverse[t] @ fp_inverse
        control.tet_shape[t] = B
        control.tet_volume[t] = volume
        k_r = model.tet_damping[t]
        coefficients = ti.Vector([0.0, 0.0])
        if k_r > 0.0:
            coefficients = ti.Vector([2.0 * k_r * model.tet_lame[t][0], k_r * model.tet_lame[t][1]]) * volume
        control.tet_damping_coefficients[t] = coefficients
        if ti.static(lanes):
            s = tet_slot[t]
            if s >= 0:
                width = ti.static(model.lane_width)
                base = (s // width) * 9 * width + s % width
                for i, j in ti.static(ti.ndrange(3, 3)):
                    lane_shape[base + (3 * i + j) * width] = B[i, j]
                row = (s // width) * 4 * width + s % width
                for r in ti.static(range(2)):
                    lane_parameters[row + r * width] = model_parameters[row + r * width] * volume


@ti.func
def _elastic_corner_forces(model: ti.template(), control: ti.template(), t, B, U, sigma, V,
                           tet_u: ti.template(), tet_v: ti.template(), tet_force: ti.template()):
    p_hat = principal_stress(model.tet_material_kind[t], model.tet_material_parameters[t], sigma)
    P = U @ ti.Matrix([[p_hat[0], 0.0, 0.0], [0.0, p_hat[1], 0.0], [0.0, 0.0, p_hat[2]]]) @ V.transpose()
    volume = control.tet_volume[t]
    if model.tet_damping[t] > 0.0 and model.tet_damping_model[t] == 0:
        tet_u[t] = U  # the diagonal damping model works in this frame (Green damping: F, left by the elastic gather)
        tet_v[t] = V
    store_corner_forces(tet_force, t, -volume * P @ B.transpose())


@ti.func
def _cofactor(F):
    """cof(F) = d det(F) / dF, columns c_i = f_j x f_k for the columns f of F."""
    f0 = ti.Vector([F[0, 0], F[1, 0], F[2, 0]])
    f1 = ti.Vector([F[0, 1], F[1, 1], F[2, 1]])
    f2 = ti.Vector([F[0, 2], F[1, 2], F[2, 2]])
    return ti.Matrix.cols([f1.cross(f2), f2.cross(f0), f0.cross(f1)])


@ti.func
def _invariants(F):
    """(I_C = |F|^2, J = det F)."""
    ic = 0.0
    for i, j in ti.static(ti.ndrange(3, 3)):
        ic += F[i, j] * F[i, j]
    return ic, F.determinant()


@ti.func
def _invariant_corner_forces(model: ti.template(), control: ti.template(), x: ti.template(),
                             tet_force: ti.template(), t):
    B = _shape_matrix(model, control, t)
    F = _edge_matrix(x, model.tet_indices[t]) @ B
    ic, J = _invariants(F)
    a, b = invariant_stress_coefficients(model.tet_material_kind[t], model.tet_material_parameters[t], ic, J)
    P = a * F + b * _cofactor(F)
    store_corner_forces(tet_force, t, -control.tet_volume[t] * P @ B.transpose())


@ti.func
def _invariant_energy(model: ti.template(), control: ti.template(), x: ti.template(), t):
    F = _edge_matrix(x, model.tet_indices[t]) @ _shape_matrix(model, control, t)
    ic, J = _invariants(F)
    return control.tet_volume[t] * invariant_energy_density(model.tet_material_kind[t],
                                                            model.tet_material_parameters[t], ic, J)


@launch.kernel
def elastic_tet_forces_invariant(model: ti.template(), control: ti.template(), x: ti.template(),
                                 tet_force: ti.template()):
    """Elastic corner forces at positions ``x`` of the tets that need no SVD and take no lanes:
    P = a F + b cof(F)."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] == 0 and model.tet_lanes[t] == 0:
            _invariant_corner_forces(model, control, x, tet_force, t)


@launch.kernel
def tet_energies_invariant(model: ti.template(), control: ti.template(), x: ti.template(), out: ti.template()):
    """Elastic energy [J] at positions ``x`` of the tets that need no SVD, from I_C and J."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] == 0:
            out[t] = _invariant_energy(model, control, x, t)


@ti.func
def _svd_read(svd: ti.types.ndarray(), t):
    """U, sigma, V of tet t from the lane scratch (fem.svd_kernels rows)."""
    U = ti.Matrix([[svd[sv.ROW_U + 3 * i + j, t] for j in ti.static(range(3))] for i in ti.static(range(3))])
    V = ti.Matrix([[svd[sv.ROW_V + 3 * i + j, t] for j in ti.static(range(3))] for i in ti.static(range(3))])
    sigma = ti.Vector([svd[sv.ROW_SIGMA + i, t] for i in ti.static(range(3))])
    return U, sigma, V


@launch.kernel
def elastic_tet_forces_scalar(model: ti.template(), control: ti.template(), x: ti.template(),
                              tet_u: ti.template(), tet_v: ti.template(), tet_force: ti.template()):
    """SVD (``ti.svd``, one tet per loop item) and elastic corner forces of every tet at positions ``x``; keeps
    U, V where diagonal damping needs them; the tets that need no SVD take the invariant form."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] != 0:
            B = _shape_matrix(model, control, t)
            F = _edge_matrix(x, model.tet_indices[t]) @ B
            U, S, V = ti.svd(F, backend.real)
            sigma = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])
            _elastic_corner_forces(model, control, t, B, U, sigma, V, tet_u, tet_v, tet_force)
        else:
            _invariant_corner_forces(model, control, x, tet_force, t)


@launch.kernel
def deformation_gradients(model: ti.template(), control: ti.template(), x: ti.template(),
                          svd: ti.types.ndarray(ndim=2)):
    """F = Ds B of every tet at positions ``x`` into rows 0-8 of the lane scratch ``svd``."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        F = _edge_matrix(x, model.tet_indices[t]) @ _shape_matrix(model, control, t)
        for i, j in ti.static(ti.ndrange(3, 3)):
            svd[sv.ROW_U + 3 * i + j, t] = F[i, j]


@launch.kernel
def elastic_tet_forces_from_svd(model: ti.template(), control: ti.template(), svd: ti.types.ndarray(ndim=2),
                                tet_u: ti.template(), tet_v: ti.template(), tet_force: ti.template()):
    """Elastic corner forces of the tets that need the SVD and take no lanes, from the U, sigma, V of the lane
    scratch ``svd``."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] != 0 and model.tet_lanes[t] == 0:
            U, sigma, V = _svd_read(svd, t)
            _elastic_corner_forces(model, control, t, _shape_matrix(model, control, t), U, sigma, V, tet_u,
                                   tet_v, tet_force)


def _lane_scratch(model):
    """The lane scratch (21, tet_count) of ``model``: allocated at its first elastic pass and kept on the Model
    (``model.svd_scratch``), so it lives and dies with it. One per Model is enough: every user fills and reads
    it within one call."""
    svd = getattr(model, "svd_scratch", None)
    if svd is None:
        svd = model.svd_scratch = sv.scratch(model.tet_count)
    return svd


def elastic_tet_forces(model, control, x, tet_u, tet_v, tet_force) -> None:
    """SVD and elastic corner forces of every tet at positions ``x`` into ``tet_force`` (tet_count, 4) [N];
    keeps U, V in ``tet_u``, ``tet_v`` (tet_count, 3, 3) where diagonal damping needs them.

    With ``backend.config().svd == "lanes"``, per tet (``model.tet_lanes``): the lane tets (:mod:`fem.lanes`:
    stable neo-Hookean without an SVD, corotated without diagonal damping) write their corner forces to
    ``model.lanes.force`` instead, so read the vertex forces with :func:`elastic_vertex_forces`; the other tets
    that need the SVD take F, the SIMD-lane SVD (:mod:`fem.svd_kernels`) and the stresses, three launches over
    a (21, tet_count) scratch; those that need none :func:`elastic_tet_forces_invariant`. Else one ``ti.svd``
    kernel. Each pass runs only if some tet takes it.
    """
    if backend.config().svd != "lanes":
        elastic_tet_forces_scalar(model, control, x, tet_u, tet_v, tet_force)
        return
    if model.has_scratch_svd_tets:
        svd = _lane_scratch(model)
        deformation_gradients(model, control, x, svd)
        sv.signed_svd_scratch(svd)
        elastic_tet_forces_from_svd(model, control, svd, tet_u, tet_v, tet_force)
    if model.has_scalar_invariant_tets:
        elastic_tet_forces_invariant(model, control, x, tet_force)
    if model.lanes is not None:
        lk.corner_forces(model, control, x)


def elastic_vertex_forces(model, control, x, tet_u, tet_v, tet_force, out) -> None:
    """Elastic forces [N] of every vertex at positions ``x`` into ``out`` (vertex_count, 3):
    :func:`elastic_tet_forces`, then the gather of each tet's corners from ``tet_force`` or, for the lane
    tets, from ``model.lanes.force``. Leaves the damping frames at ``x`` for the damping products: U, V of
    the diagonal-damped tets in ``tet_u``, ``tet_v``, F = Ds B of the Green-damped tets in ``tet_u`` (which
    the products then read instead of forming F again)."""
    elastic_tet_forces(model, control, x, tet_u, tet_v, tet_force)
    gather_elastic_vertex_forces(model, control, x, tet_force, model.lane_force, tet_u, out)


def elastic_corner_forces(model, tet_force):
    """The corner forces [N] of the last :func:`elastic_tet_forces` call, shape (tet_count, 4, 3), float64."""
    forces = tet_force.to_numpy().astype(np.float64)
    if model.lanes is not None:
        tets, lane_forces = model.lanes.host_forces()
        forces[tets] = lane_forces
    return forces


@ti.func
def damping_corner_forces(model: ti.template(), control: ti.template(), w: ti.template(), tet_u: ti.template(),
                          tet_v: ti.template(), tet_force: ti.template(), t):
    """Corner forces of tet t's damping stress for velocities ``w``: with c = (2 beta V0', alpha V0'),
    G = -(c0 e + c1 tr(e) I) in the damping model's frame, mapped back and times B^T. The frame is that of the
    last elastic pass (:func:`elastic_tet_forces`): U, V in ``tet_u``, ``tet_v`` for diagonal damping, F in
    ``tet_u`` for Green damping."""
    c = control.tet_damping_coefficients[t]
    G = ti.Matrix.zero(float, 3, 3)
    if c[0] > 0.0 or c[1] > 0.0:
        idx = model.tet_indices[t]
        B = control.tet_shape[t]
        f_dot = _edge_matrix(w, idx) @ B
        eye = ti.Matrix.identity(float, 3)
        P = ti.Matrix.zero(float, 3, 3)
        if model.tet_damping_model[t] == 0:
            U = tet_u[t]
            V = tet_v[t]
            r = U.transpose() @ f_dot @ V
            e = 0.5 * (r + r.transpose())
            P = U @ (c[0] * e + c[1] * e.trace() * eye) @ V.transpose()
        else:
            F = tet_u[t]
            r = F.transpose() @ f_dot
            e = 0.5 * (r + r.transpose())
            P = F @ (c[0] * e + c[1] * e.trace() * eye)
        G = -P @ B.transpose()
    store_corner_forces(tet_force, t, G)


@ti.func
def damping_pass(model: ti.template(), control: ti.template(), w: ti.template(), tet_u: ti.template(),
                 tet_v: ti.template(), tet_force: ti.template()):
    """The loop of :func:`damping_tet_forces`, for kernels that fuse it with other work."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        damping_corner_forces(model, control, w, tet_u, tet_v, tet_force, t)


@launch.kernel
def damping_tet_forces(model: ti.template(), control: ti.template(), w: ti.template(), tet_u: ti.template(),
                       tet_v: ti.template(), tet_force: ti.template()):
    """Corner forces D(x) w of the damping stress for velocities ``w``, at the positions x of the last
    :func:`elastic_tet_forces` call (whose frames ``tet_u``, ``tet_v`` hold)."""
    damping_pass(model, control, w, tet_u, tet_v, tet_force)


@launch.kernel
def gather_vertex_forces(model: ti.template(), tet_force: ti.template(), out: ti.template()):
    """out[i] = sum of the corner forces of vertex i, in the Model's fixed incidence order."""
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        total = ti.Vector([0.0, 0.0, 0.0])
        for e in range(model.vertex_incidence_offsets[i], model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_entries[e]
            total += tet_force[entry // 4, entry % 4]
        out[i] = total


@launch.kernel
def gather_elastic_vertex_forces(model: ti.template(), control: ti.template(), x: ti.template(),
                                 tet_force: ti.template(), lane_force: ti.types.ndarray(ndim=1),
                                 tet_u: ti.template(), out: ti.template()):
    """:func:`gather_vertex_forces` for the elastic pass: each vertex's corners of non-lane tets from
    ``tet_force``, then those of lane tets (``model.tet_lanes``, after ``model.vertex_incidence_split``) from
    the slot-major ``lane_force`` of :mod:`fem.lanes`: first the lane tets' corners 0 (up to
    ``model.vertex_incidence_lane_split``), each formed from its slot's 9 values from lane entry e on as the
    lane kernels form it, 0 - (f1 + f2 + f3) per component; then corners 1-3, their x, y, z at e, e + 1, e + 2.
    In the same launch, where the arena has Green damping, F = Ds B at ``x`` of its Green-damped tets into
    ``tet_u`` (the frame their damping products read).

    Every elastic gather of every arena is this one kernel, lane tets or not: under Taichi's fast math (on
    until session 15, docs/decisions.md) two kernels that add the same terms in the same order could round
    differently (measured: a variant with a per-entry branch between the buffers, and one specialised to
    all-lane arenas, each differed in the last bits from the others), so one code path keeps a body's bits the
    same in any arena. On an arena without lane tets it gives the bits of :func:`gather_vertex_forces`
    (measured, f32 and f64)."""
    if ti.static(model.has_green_damping):
        ti.loop_config(serialize=model.serial_tets)
        for t in range(model.tet_count):
            if model.tet_damping[t] > 0.0 and model.tet_damping_model[t] == 1:
                tet_u[t] = _edge_matrix(x, model.tet_indices[t]) @ _shape_matrix(model, control, t)
    ti.loop_config(serialize=model.serial_vertices)
    for i in range(model.vertex_count):
        total = ti.Vector([0.0, 0.0, 0.0])
        split = model.vertex_incidence_split[i]
        for e in range(model.vertex_incidence_offsets[i], split):
            entry = model.vertex_incidence_entries[e]
            total += tet_force[entry // 4, entry % 4]
        lane_split = model.vertex_incidence_lane_split[i]
        for e in range(split, lane_split):
            entry = model.vertex_incidence_lane_entries[e]
            total += ti.Vector([0.0 - (lane_force[entry + d] + lane_force[entry + 3 + d]
                                       + lane_force[entry + 6 + d]) for d in ti.static(range(3))])
        for e in range(lane_split, model.vertex_incidence_offsets[i + 1]):
            entry = model.vertex_incidence_lane_entries[e]
            total += ti.Vector([lane_force[entry + d] for d in ti.static(range(3))])
        out[i] = total


@ti.func
def _tet_energy(model: ti.template(), control: ti.template(), t, sigma):
    return control.tet_volume[t] * energy_density(model.tet_material_kind[t], model.tet_material_parameters[t], sigma)


@launch.kernel
def tet_energies_scalar(model: ti.template(), control: ti.template(), x: ti.template(), out: ti.template()):
    """Elastic energy of every tet [J] at positions ``x`` (``ti.svd``)."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] != 0:
            F = _edge_matrix(x, model.tet_indices[t]) @ _shape_matrix(model, control, t)
            _, S, _ = ti.svd(F, backend.real)
            out[t] = _tet_energy(model, control, t, ti.Vector([S[0, 0], S[1, 1], S[2, 2]]))
        else:
            out[t] = _invariant_energy(model, control, x, t)


@launch.kernel
def tet_energies_from_svd(model: ti.template(), control: ti.template(), svd: ti.types.ndarray(ndim=2),
                          out: ti.template()):
    """Elastic energy [J] of the tets that need the SVD, from the sigma of the lane scratch ``svd``."""
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        if model.tet_needs_svd[t] != 0:
            sigma = ti.Vector([svd[sv.ROW_SIGMA + i, t] for i in ti.static(range(3))])
            out[t] = _tet_energy(model, control, t, sigma)


def tet_energies(model, control, x, out) -> None:
    """Elastic energy of every tet [J] at positions ``x`` into ``out`` (tet_count,), with the SVD that
    :func:`elastic_tet_forces` uses."""
    if backend.config().svd != "lanes":
        tet_energies_scalar(model, control, x, out)
        return
    if model.needs_svd:
        svd = _lane_scratch(model)
        deformation_gradients(model, control, x, svd)
        sv.signed_svd_scratch(svd)
        tet_energies_from_svd(model, control, svd, out)
    if model.has_invariant_tets:
        tet_energies_invariant(model, control, x, out)


@launch.kernel
def max_strain_rate(model: ti.template(), control: ti.template(), v: ti.template()) -> float:
    """max over tets of max |F_dot_ij| [1/s] (an exact max, so order-independent)."""
    result = 0.0
    ti.loop_config(serialize=model.serial_tets)
    for t in range(model.tet_count):
        f_dot = _edge_matrix(v, model.tet_indices[t]) @ _shape_matrix(model, control, t)
        m = 0.0
        for a, b in ti.static(ti.ndrange(3, 3)):
            m = ti.max(m, ti.abs(f_dot[a, b]))
        ti.atomic_max(result, m)
    return result
