"""The SIMD-lane 3x3 SVD (fem.svd_kernels) against the float64 numpy oracle fem.svd.signed_svd, and the elastic
forces it gives against the ti.svd path, in float64 (this process) and float32 (a subprocess: Taichi's precision
is per process).

Matrix families: random, deformation gradients, near-singular, rank 2, rank 1, reflections and repeated
singular values, rotations, identity, -identity, zero, inverted, and scaled by 1e-6 and 1e6. Checked: sigma
error / |F|, reconstruction |U diag(sigma) V^T - F| / |F|, det U = det V = 1 and orthogonality, the order
sigma1 >= sigma2 >= |sigma3|, sign(sigma3) = sign(det F), no NaN; results bitwise independent of the lane a
matrix sits in and repeatable.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from fem.svd import signed_svd

#: precision -> (sigma error, reconstruction, |det - 1| and orthogonality), each relative to |F| where it
#: applies. Measured worst cases (2^18 matrices per family, bench/svd.py families): f32 7e-7, 2.7e-5, 1.3e-6;
#: f64 1.3e-15, 6.7e-14, 2.4e-15.
TOLERANCES = {"f32": (1e-5, 1e-4, 1e-5), "f64": (1e-12, 1e-12, 1e-12)}
#: Elastic corner forces, lanes against ti.svd, relative to the largest corner force.
FORCE_TOLERANCE = {"f32": 2e-5, "f64": 1e-9}


def _families(rng, k=256):
    """name -> matrices, shape (k, 3, 3)."""
    q, _ = np.linalg.qr(rng.standard_normal((k, 3, 3)))
    rotations = q * np.sign(np.linalg.det(q))[:, None, None]
    rank2 = rng.standard_normal((k, 3, 2)) @ rng.standard_normal((k, 2, 3))
    rank1 = rng.standard_normal((k, 3, 1)) @ rng.standard_normal((k, 1, 3))
    inverted = np.eye(3) + 0.3 * rng.standard_normal((k, 3, 3))
    inverted[:, :, 0] *= -1.0
    repeated = np.stack([np.ones(k), np.ones(k), rng.uniform(0.2, 1.0, k)], 1)
    other = rotations[rng.permutation(k)]
    eye = np.broadcast_to(np.eye(3), (k, 3, 3))
    return {
        "uniform": rng.uniform(-1.0, 1.0, (k, 3, 3)),
        "deformation": eye + 0.3 * rng.standard_normal((k, 3, 3)),
        "near_singular": rank2 + 1e-6 * rng.standard_normal((k, 3, 3)),
        "rank2": rank2,
        "rank1": rank1,
        "reflection": rotations * np.array([1.0, 1.0, -1.0]),  # Q diag(1, 1, -1): sigma = (1, 1, -1)
        "repeated": np.einsum("nij,nj,nkj->nik", rotations, repeated, other),
        "repeated_inverted": np.einsum("nij,nj,nkj->nik", rotations, repeated * [1.0, 1.0, -1.0], other),
        "rotation": rotations,
        "identity": eye.copy(),
        "minus_identity": -eye,
        "zero": np.zeros((k, 3, 3)),
        "inverted": inverted,
        "diagonal": np.einsum("ni,ij->nij", rng.uniform(-2.0, 2.0, (k, 3)), np.eye(3)),
        "tiny": 1e-6 * rng.uniform(-1.0, 1.0, (k, 3, 3)),
        "huge": 1e6 * rng.uniform(-1.0, 1.0, (k, 3, 3)),
    }


def _matrices():
    families = _families(np.random.default_rng(7))
    names = np.concatenate([[name] * len(a) for name, a in families.items()])
    return np.concatenate(list(families.values())), names


def _check(A, names, U, sigma, V, precision):
    """Assert every property of the module docstring; failures name the family and the matrix."""
    tol_sigma, tol_rec, tol_det = TOLERANCES[precision]
    norm = np.linalg.norm(A, axis=(1, 2))
    scale = np.where(norm > 0.0, norm, 1.0)
    for label, value in (("U", U), ("sigma", sigma), ("V", V)):
        bad = ~np.isfinite(value).reshape(len(A), -1).all(axis=1)
        assert not bad.any(), f"{label} not finite for {sorted(set(names[bad]))}"

    def expect(ok, what):
        bad = np.flatnonzero(~ok)
        assert bad.size == 0, f"{what} fails for {sorted(set(names[bad]))} (first: matrix {bad[0]})"

    _, sigma_ref, _ = signed_svd(A)
    error = np.abs(sigma - sigma_ref).max(axis=1) / scale
    expect(error <= tol_sigma, f"sigma error / |F| <= {tol_sigma} (worst {error.max():.2e})")
    rec = np.linalg.norm(np.einsum("nij,nj,nkj->nik", U, sigma, V) - A, axis=(1, 2)) / scale
    expect(rec <= tol_rec, f"reconstruction / |F| <= {tol_rec} (worst {rec.max():.2e})")
    eye = np.eye(3)
    for label, R in (("U", U), ("V", V)):
        expect(np.abs(np.linalg.det(R) - 1.0) <= tol_det, f"det {label} = 1")
        expect(np.abs(np.swapaxes(R, 1, 2) @ R - eye).max(axis=(1, 2)) <= tol_det, f"{label} orthogonal")
    slack = tol_sigma * scale
    expect((sigma[:, 0] >= sigma[:, 1] - slack) & (sigma[:, 1] >= np.abs(sigma[:, 2]) - slack),
           "sigma1 >= sigma2 >= |sigma3|")
    expect(sigma[:, 0] >= -slack, "sigma1 >= 0")
    det = np.linalg.det(A)
    clear = np.abs(det) > 1e-4 * norm ** 3
    expect(~clear | (np.sign(sigma[:, 2]) == np.sign(det)), "sign(sigma3) = sign(det F)")
    zero = names == "zero"
    assert np.array_equal(sigma[zero], np.zeros_like(sigma[zero])), "the zero matrix has sigma = 0"


def _lane_svd(A):
    """U, sigma, V of A (n, 3, 3) through the lane scratch, as float64 arrays."""
    from fem import svd_kernels as sv

    svd = sv.scratch(len(A))
    host = svd.to_numpy()
    host[:9, :len(A)] = A.reshape(len(A), 9).T
    svd.from_numpy(host)
    sv.signed_svd_scratch(svd)
    out = svd.to_numpy().astype(np.float64)[:, :len(A)]
    return (out[sv.ROW_U:sv.ROW_U + 9].T.reshape(-1, 3, 3), out[sv.ROW_SIGMA:sv.ROW_SIGMA + 3].T,
            out[sv.ROW_V:sv.ROW_V + 9].T.reshape(-1, 3, 3))


def _force_case():
    """An arena of four bodies (all materials, diagonal damping so U and V are kept), deformed at random with
    a few tets inverted. Returns (model, control, state)."""
    from fem.generators import bcc_tet_mesh, box_tet_mesh
    from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean
    from fem.model import ModelBuilder

    materials = [Corotated(youngs_modulus=1e5, poisson_ratio=0.3),
                 HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3, hardening_strain=0.05,
                                    hardening_factor=5.0),
                 StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.45),
                 NeoHookeanExtrapolated(youngs_modulus=1e5, poisson_ratio=0.3, j_threshold=0.6)]
    meshes = [box_tet_mesh((3, 3, 3), (0.3, 0.3, 0.3)), bcc_tet_mesh((2, 2, 2), 0.1),
              box_tet_mesh((4, 2, 2), (0.4, 0.2, 0.2)), box_tet_mesh((2, 2, 3), (0.2, 0.2, 0.3))]
    builder = ModelBuilder()
    for i, (mesh, material) in enumerate(zip(meshes, materials)):
        builder.add_body(mesh, material, name=f"b{i}", damping=0.01, damping_model="diagonal")
    model = builder.finalize()
    rng = np.random.default_rng(3)
    x = model.host_rest_positions * rng.uniform(0.8, 1.2, 3)
    x += 0.02 * rng.standard_normal((model.vertex_count, 3))
    x[model.host_tets[::37, 0]] = x[model.host_tets[::37, 1]] * 2.0 - x[model.host_tets[::37, 0]]  # inversions
    state, control = model.state(), model.control()
    state.set(positions=x)
    return model, control, state


def _corner_forces_both_ways(model, control, state):
    """Elastic corner forces [N] (tet_count, 4, 3) with ti.svd and with the lanes, and tet energies [J] both
    ways."""
    import taichi as ti

    from fem import force_kernels as fk
    from fem import svd_kernels as sv

    T = model.tet_count
    tet_u, tet_v = (ti.Matrix.field(3, 3, float, T) for _ in range(2))
    tet_force = ti.Vector.field(3, float, (T, 4))
    energy = ti.field(float, T)
    fk.elastic_tet_forces_scalar(model, control, state.x, tet_u, tet_v, tet_force)
    scalar = tet_force.to_numpy().astype(np.float64)
    fk.tet_energies_scalar(model, control, state.x, energy)
    scalar_energy = energy.to_numpy().astype(np.float64)
    svd = sv.scratch(T)
    fk.deformation_gradients(model, control, state.x, svd)
    sv.signed_svd_scratch(svd)
    fk.elastic_tet_forces_from_svd(model, control, svd, tet_u, tet_v, tet_force)
    lanes = tet_force.to_numpy().astype(np.float64)
    fk.tet_energies_from_svd(model, control, svd, energy)
    return scalar, lanes, scalar_energy, energy.to_numpy().astype(np.float64)


def _check_forces(scalar, lanes, scalar_energy, lanes_energy, precision):
    scale = np.abs(scalar).max()
    assert scale > 1.0  # the deformation is real: forces of order newtons, not round-off
    assert np.isfinite(lanes).all()
    diff = np.abs(lanes - scalar).max() / scale
    assert diff <= FORCE_TOLERANCE[precision], f"lanes vs ti.svd corner forces differ by {diff:.2e} of the max"
    energy_diff = np.abs(lanes_energy - scalar_energy).max() / np.abs(scalar_energy).max()
    assert energy_diff <= FORCE_TOLERANCE[precision], f"tet energies differ by {energy_diff:.2e} of the max"


def test_lane_svd_f64(taichi_f64):
    A, names = _matrices()
    _check(A, names, *_lane_svd(A), "f64")


def test_lane_svd_is_lane_independent_and_repeatable(taichi_f64):
    """A matrix decomposes to the same bits in any lane and block, on every call (no cross-lane arithmetic),
    so an arena's results do not depend on where a body sits in it."""
    A, _ = _matrices()
    first = _lane_svd(A)
    shifted = _lane_svd(np.concatenate([np.eye(3)[None].repeat(3, 0), A]))
    again = _lane_svd(A)
    for a, b, c in zip(first, shifted, again):
        assert np.array_equal(a, b[3:]) and np.array_equal(a, c)


def test_lane_svd_bits_do_not_depend_on_block_mates(taichi_f64):
    """A lane stops sweeping once its own S is diagonal to round-off and keeps its values while its block-mates
    sweep on: a matrix that converges at once (a rotation) and one that needs every sweep (uniform entries) get
    the same bits in a block of their own kind and in a block of the other kind (f32 in
    :func:`test_lane_svd_and_forces_f32`)."""
    _check_block_mates()


def _check_block_mates():
    from fem import backend, svd_kernels as sv

    precision = backend.config().precision
    width = sv.lane_width(precision)
    families = _families(np.random.default_rng(11), k=4 * width)
    easy, hard = families["rotation"], families["uniform"]
    alone_easy, alone_hard = _lane_svd(easy), _lane_svd(hard)
    # Block b holds easy[b] in lane 0 and width - 1 hard matrices, then the same the other way round.
    mixed = np.concatenate([np.concatenate([easy[b:b + 1], hard[b * (width - 1):(b + 1) * (width - 1)]])
                            for b in range(4)] + [np.concatenate([hard[b:b + 1], easy[b * (width - 1):
                                                                                     (b + 1) * (width - 1)]])
                                                  for b in range(4)])
    out = _lane_svd(mixed)
    for part_alone, part_mixed in zip((alone_easy, alone_hard), (slice(0, 4 * width), slice(4 * width, None))):
        lane0 = np.arange(4) * width
        for a, m in zip(part_alone, out):
            assert np.array_equal(a[:4], m[part_mixed][lane0])
    # The early stop loses nothing: the full sweeps (no lane stops) agree to round-off.
    full = _lane_svd_sweeping_fully(mixed)
    scale = np.linalg.norm(mixed, axis=(1, 2))[:, None]
    unit = np.finfo(np.float32 if precision == "f32" else np.float64).eps
    difference = np.abs(np.abs(full[1]) - np.abs(out[1])).max() / scale.max()
    assert difference <= 8.0 * unit, f"early stop moved sigma by {difference:.2e} |F|"


def _lane_svd_sweeping_fully(A):
    """:func:`_lane_svd` with every lane taking every sweep (``converged`` 0)."""
    from fem import backend, svd_kernels as sv

    svd = sv.scratch(len(A))
    host = svd.to_numpy()
    host[:9, :len(A)] = A.reshape(len(A), 9).T
    svd.from_numpy(host)
    precision = backend.config().precision
    with sv.vector_lanes():
        sv.svd_lanes(svd, sv.lane_width(precision), sv.sweeps(precision), sv.tiny(precision), 0.0)
    out = svd.to_numpy().astype(np.float64)[:, :len(A)]
    return (out[sv.ROW_U:sv.ROW_U + 9].T.reshape(-1, 3, 3), out[sv.ROW_SIGMA:sv.ROW_SIGMA + 3].T,
            out[sv.ROW_V:sv.ROW_V + 9].T.reshape(-1, 3, 3))


def test_lane_svd_restores_matrix_scalarisation(taichi_f64):
    """Only the lane kernel compiles with real_matrix_scalarize off; every other kernel keeps the default."""
    import taichi as ti

    _lane_svd(np.eye(3)[None])
    assert ti.lang.impl.current_cfg().real_matrix_scalarize


def test_lane_forces_match_ti_svd_f64(taichi_f64):
    _check_forces(*_corner_forces_both_ways(*_force_case()), "f64")


def test_backend_svd_choice(taichi_f64):
    from fem import backend

    assert backend.config().svd == "lanes"
    with pytest.raises(ValueError, match="CPU-only"):
        backend.init(arch="cuda", precision="f64", svd="lanes")
    with pytest.raises(ValueError, match="backend svd"):
        backend.init(precision="f64", svd="fast")
    with pytest.raises(RuntimeError, match="already initialised"):
        backend.init(precision="f64", svd="scalar")


F32_SCRIPT = """
import json, sys
import numpy as np
from fem import backend
backend.init(precision="f32", threads=1)
sys.path.insert(0, {tests!r})
import test_svd_lanes as t
A = np.load({matrices!r})
U, sigma, V = t._lane_svd(A)
t._check_block_mates()
scalar, lanes, scalar_energy, lanes_energy = t._corner_forces_both_ways(*t._force_case())
np.savez({out!r}, U=U, sigma=sigma, V=V, scalar=scalar, lanes=lanes, scalar_energy=scalar_energy,
         lanes_energy=lanes_energy)
"""


def test_lane_svd_and_forces_f32(tmp_path):
    """The float32 lanes (16 per register): the same properties at single-precision tolerances."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    A, names = _matrices()
    np.save(tmp_path / "A.npy", A)
    script = tmp_path / "f32.py"
    script.write_text(F32_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)),
                                        matrices=str(tmp_path / "A.npy"), out=str(tmp_path / "out.npz")))
    done = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": root})
    assert done.returncode == 0, done.stderr
    out = np.load(tmp_path / "out.npz")
    # The oracle is float64 on the float32-rounded inputs the kernel saw.
    _check(A.astype(np.float32).astype(np.float64), names, out["U"], out["sigma"], out["V"], "f32")
    _check_forces(out["scalar"], out["lanes"], out["scalar_energy"], out["lanes_energy"], "f32")
