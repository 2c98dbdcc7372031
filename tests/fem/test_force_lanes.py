"""The elastic corner forces on SIMD lanes (fem.lanes: stable neo-Hookean in fem.snh_lane_kernels, corotated
and spline-hardening corotated in fem.corotated_lane_kernels) against the float64 numpy oracle
(fem.materials.first_piola through the signed SVD), in float64 (this process) and float32 (a subprocess:
Taichi's precision is per process).

The arena mixes every path of the elastic pass: stable neo-Hookean without damping and with Green damping,
corotated and spline-hardening corotated (lanes), stable neo-Hookean and corotated with diagonal damping (SVD
frame, so the scratch SVD passes), the extrapolated neo-Hookean (the scalar invariant pass), deformed at
random with some tets inverted, with tet counts that are not whole lane blocks. Checked: which tets take the
lanes, corner forces against the oracle, the vertex forces as the sum of the corner forces, zero net force
and torque per tet, the same bits for a body alone and in the arena, and each vertex's incidence entries in
the parts the elastic gather reads.
"""

import os
import subprocess
import sys

import numpy as np

#: Corner forces against the float64 oracle, relative to the largest corner force of the tet's body. Measured:
#: f64 up to 2.5e-15 on the lanes and 1.9e-15 on the other paths, f32 7.5e-7 and 9.2e-7 (the oracle on the
#: float32-rounded positions).
FORCE_TOLERANCE = {"f32": 1e-5, "f64": 1e-12}


def _bodies():
    from fem.generators import bcc_tet_mesh, box_tet_mesh
    from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean

    snh = StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.45)
    corotated = Corotated(youngs_modulus=1e5, poisson_ratio=0.3)
    # h = 0.05: the random deformation's strains (up to about 0.3, and the inversions) fall on both branches.
    hardening = HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.4, hardening_strain=0.05,
                                   hardening_factor=4.0)
    return [  # (name, mesh, material, damping, damping model, takes the lanes)
        ("lanes", box_tet_mesh((3, 2, 3), (0.3, 0.2, 0.3)), snh, 0.0, "green", True),
        ("corotated", bcc_tet_mesh((2, 2, 2), 0.1), corotated, 0.0, "green", True),
        ("hardening", box_tet_mesh((3, 2, 2), (0.3, 0.2, 0.2)), hardening, 0.01, "green", True),
        ("corotated_diagonal", bcc_tet_mesh((2, 1, 2), 0.1), corotated, 0.01, "diagonal", False),
        ("lanes_green", box_tet_mesh((2, 3, 3), (0.2, 0.3, 0.3)), snh, 0.01, "green", True),
        ("snh_diagonal", box_tet_mesh((2, 2, 3), (0.2, 0.2, 0.3)), snh, 0.01, "diagonal", False),
        ("extrapolated", box_tet_mesh((3, 3, 1), (0.3, 0.3, 0.1)),
         NeoHookeanExtrapolated(youngs_modulus=1e5, poisson_ratio=0.3, j_threshold=0.6), 0.0, "green", False),
    ]


def _arena(names=None):
    """(model, solver, state, control, bodies) with the named bodies (all by default), deformed at random
    (the same deformation of each body whichever others share the arena), a few tets inverted."""
    from fem.model import ModelBuilder
    from fem.solver import Solver

    bodies = [b for b in _bodies() if names is None or b[0] in names]
    builder = ModelBuilder()
    positions = []
    for i, (name, mesh, material, damping, damping_model, _) in enumerate(_bodies()):
        rng = np.random.default_rng(10 + i)
        x = mesh.vertices * rng.uniform(0.8, 1.2, 3) + 0.02 * rng.standard_normal((mesh.vertex_count, 3))
        flip = mesh.tets[::29]
        x[flip[:, 0]] = 2.0 * x[flip[:, 1]] - x[flip[:, 0]]  # inversions
        if any(b[0] == name for b in bodies):
            builder.add_body(mesh, material, name=name, damping=damping, damping_model=damping_model)
            positions.append(x)
    model = builder.finalize()
    state, control = model.state(), model.control()
    state.set(positions=np.concatenate(positions))
    return model, Solver(model), state, control, bodies


def _oracle(model, x):
    """float64 corner forces (tet_count, 4, 3) [N]: G = -V0 P(F) B^T, P from fem.materials.first_piola."""
    from fem.materials import first_piola

    tets = model.host_tets
    Ds = np.stack([x[tets[:, k]] - x[tets[:, 0]] for k in (1, 2, 3)], axis=2)
    F = Ds @ model.host_rest_inverse
    out = np.zeros((model.tet_count, 4, 3))
    for b in model.bodies:
        ts = slice(b.tet_start, b.tet_start + b.tet_count)
        P = first_piola(b.material, F[ts])
        G = -model.host_rest_volume[ts, None, None] * P @ model.host_rest_inverse[ts].transpose(0, 2, 1)
        out[ts, 1:] = G.transpose(0, 2, 1)
        out[ts, 0] = -G.sum(axis=2)
    return out


def _results(names=None):
    """Corner forces, vertex forces, the oracle, positions and the lane mask of an arena, as float64."""
    model, solver, state, control, bodies = _arena(names)
    corner = solver.tet_corner_forces(state, control)
    vertex = solver.forces(state, control)
    x = state.positions()
    return corner, vertex, _oracle(model, x), x, model.host_tets, model.host_tet_lanes, model.host_tet_body


def _check(corner, vertex, oracle, x, tets, lanes, tet_body, precision):
    scale = np.abs(oracle).max()
    assert lanes.any() and not lanes.all()
    # Relative to the largest corner force of the tet's own body (bodies' forces differ by 40x here).
    body_scale = np.array([np.abs(oracle[tet_body == b]).max() for b in range(tet_body.max() + 1)])
    assert body_scale.min() > 100.0  # a real deformation: forces of newtons, not round-off
    diff = np.abs(corner - oracle).max(axis=(1, 2)) / body_scale[tet_body]
    assert diff[lanes].max() <= FORCE_TOLERANCE[precision], f"lane tets off by {diff[lanes].max():.2e}"
    assert diff[~lanes].max() <= FORCE_TOLERANCE[precision], f"other tets off by {diff[~lanes].max():.2e}"
    gathered = np.zeros_like(vertex)
    np.add.at(gathered, tets.ravel(), corner.reshape(-1, 3))
    assert np.abs(vertex - gathered).max() <= (1e-6 if precision == "f32" else 1e-13) * scale
    # Each tet's forces have no net force or torque (rotation invariance of the energy).
    net = np.abs(corner.sum(axis=1)).max()
    torque = np.abs(np.cross(x[tets], corner).sum(axis=1)).max()
    size = np.abs(x).max()
    tolerance = 10.0 * FORCE_TOLERANCE[precision] * scale
    assert net <= tolerance and torque <= tolerance * size, (net, torque)


def test_lanes_take_the_tets_they_serve(taichi_f64):
    model, *_ , bodies = _arena()
    for i, (name, mesh, *_, takes_lanes) in enumerate(bodies):
        mask = model.host_tet_lanes[model.host_tet_body == i]
        assert mask.all() if takes_lanes else not mask.any(), name
    assert model.tet_count % model.lanes.width != 0  # the last block is padded
    assert _arena(["lanes"])[0].host_tet_lanes.all()
    assert _arena(["corotated"])[0].host_tet_lanes.all()
    assert _arena(["snh_diagonal", "corotated_diagonal", "extrapolated"])[0].lanes is None


def test_corner_and_vertex_forces_match_the_oracle_f64(taichi_f64):
    _check(*_results(), "f64")


def test_each_vertex_lists_its_corners_in_the_gathers_parts(taichi_f64):
    """Each vertex's incidence entries, against the meshes' own incidence lists: exactly its corners, in three
    parts (non-lane tets, lane tets at their corner 0, lane tets at corners 1-3), each in the mesh's order, and
    each lane entry where the gather reads it in the 9-value lane buffer (fem.lanes): a corner 1-3 at its x
    component, a corner 0 at its slot's first value."""
    model, *_ = _arena()
    lanes, offsets = model.lanes, model.host_incidence_offsets
    assert model.host_tet_lanes.any() and not model.host_tet_lanes.all()
    for body, (_, mesh, *_) in zip(model.bodies, _bodies()):
        mesh_offsets, mesh_entries = mesh.vertex_tet_incidence
        for v in range(body.vertex_count):
            i = body.vertex_start + v
            mine = mesh_entries[mesh_offsets[v]:mesh_offsets[v + 1]] + 4 * body.tet_start
            lane = model.host_tet_lanes[mine // 4]
            parts = (mine[~lane], mine[lane & (mine % 4 == 0)], mine[lane & (mine % 4 != 0)])
            bounds = (offsets[i], model.host_incidence_split[i], model.host_incidence_lane_split[i],
                      offsets[i + 1])
            for part, start, end in zip(parts, bounds[:-1], bounds[1:]):
                assert np.array_equal(model.host_incidence_entries[start:end], part), (body.name, v)
            at = model.host_incidence_lane_entries[bounds[1]:bounds[3]]
            slot = lanes.host_tet_slot[np.concatenate(parts[1:]) // 4]
            corner = np.concatenate(parts[1:]) % 4
            assert (slot >= 0).all()
            assert np.array_equal(at, np.where(corner == 0, 9 * slot, 9 * slot + 3 * (corner - 1)))


#: Bodies compared alone and in the arena: one on each lane kernel, and one beside them (whose arena alone
#: has no lanes).
ALONE = ("lanes_green", "hardening", "corotated_diagonal")


def test_a_body_gets_the_same_bits_alone_and_in_the_arena(taichi_f64):
    arena = _results()
    for name in ALONE:
        _check_alone_and_in_arena(arena, _results([name]), name)


def _check_alone_and_in_arena(arena, alone, name):
    corner, vertex, _, _, tets, _, tet_body = arena
    in_arena = tet_body == [b[0] for b in _bodies()].index(name)
    assert np.array_equal(corner[in_arena], alone[0]), name
    assert np.array_equal(vertex[np.unique(tets[in_arena])], alone[1]), name


F32_SCRIPT = """
import sys
import numpy as np
from fem import backend
backend.init(precision="f32", threads=2)
sys.path.insert(0, {tests!r})
import test_force_lanes as t
arrays = list(t._results())
for name in t.ALONE:
    arrays += t._results([name])
np.savez({out!r}, *arrays)
"""


def test_lanes_f32(tmp_path):
    """The float32 lanes (16 per register): the same checks at single-precision tolerances."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    script = tmp_path / "f32.py"
    script.write_text(F32_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)),
                                        out=str(tmp_path / "out.npz")))
    done = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": root})
    assert done.returncode == 0, done.stderr
    out = np.load(tmp_path / "out.npz")
    arrays = [out[f"arr_{i}"] for i in range(7 * (1 + len(ALONE)))]
    arena = arrays[:7]
    # The oracle is float64 on the float32-rounded positions the kernels saw.
    _check(*arena, "f32")
    for i, name in enumerate(ALONE):
        _check_alone_and_in_arena(arena, arrays[7 * (i + 1):7 * (i + 2)], name)


def test_the_lane_width_does_not_change_the_bits(taichi_f64, monkeypatch):
    """The arena stepped with the lane width this CPU gets (fem.backend.cpu_vector_bits) and with half of it:
    each lane computes its own tet, so the forces and a few full steps (both damping solves) are bitwise the
    same, and an AVX2 machine (8 f32 / 4 f64 lanes) runs the AVX-512 width's arithmetic."""
    from fem import svd_kernels as sv

    native = sv.lane_width("f64")
    runs = []
    for width in (native, native // 2):
        monkeypatch.setattr(sv, "lane_width", lambda precision, width=width: width)
        model, solver, state, control, _ = _arena()
        assert model.lanes.width == width
        forces = solver.tet_corner_forces(state, control)
        for _ in range(3):
            solver.step(state, state, control, 0.2 * model.cfl_dt)
        runs.append((forces, state.positions(), state.velocities()))
    for a, b, what in zip(*runs, ("corner forces", "positions", "velocities")):
        assert np.array_equal(a, b), f"{what} differ between lane widths {native} and {native // 2}"
