"""Serial and parallel loops (``Model(loops=...)``, :func:`fem.backend.serial_loop`) step the same bits.

A small arena runs its loops on the calling thread, a large one hands them to the worker threads; the choice
only changes speed, so a body must step bitwise the same either way (or a character would step differently
alone than in a crowd, and an MPI rank's arena differently from the one-process arena). The scene exercises
every loop of a substep: four materials, both damping models, pins, a plane collider with friction (sliding
and sticking contacts), the volume projection and target springs. The f32 run (the default precision, and
where a first version differed: the lane SVD serialized rounds differently) goes in a subprocess, because
the precision is fixed per process.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

SCENE = textwrap.dedent('''
    import numpy as np
    from collision import ColliderPlane
    from fem.generators import bcc_tet_mesh, box_tet_mesh
    from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean
    from fem.model import ModelBuilder
    from fem.solver import Solver
    from fem.volume import VolumeProjection

    def run(loops, steps=12):
        materials = [Corotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0),
                     HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1100.0,
                                        hardening_strain=0.05, hardening_factor=5.0),
                     StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.45, density=900.0),
                     NeoHookeanExtrapolated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0,
                                            j_threshold=0.6)]
        meshes = [box_tet_mesh((3, 2, 2), (0.3, 0.2, 0.2), origin=(0.0, 0.002, 0.0)),
                  bcc_tet_mesh((2, 2, 2), 0.1),
                  box_tet_mesh((2, 2, 3), (0.2, 0.2, 0.3), origin=(0.5, 0.001, 0.0)),
                  box_tet_mesh((2, 1, 2), (0.2, 0.1, 0.2), origin=(-0.5, 0.003, 0.0))]
        builder = ModelBuilder()
        for i, (mesh, material) in enumerate(zip(meshes, materials)):
            builder.add_body(mesh, material, name=f"b{i}", damping=0.01 * (i + 1),
                             damping_model="diagonal" if i % 2 == 0 else "green")
        model = builder.finalize(loops=loops)
        solver = Solver(model, volume=VolumeProjection(model, bodies=[2]))
        state, control = model.state(), model.control()
        rng = np.random.default_rng(3)
        n = model.vertex_count
        x0 = model.host_rest_positions
        state.set(positions=x0 + 0.004 * rng.standard_normal((n, 3)),
                  velocities=0.3 * rng.standard_normal((n, 3)) + [0.4, -1.5, 0.0])
        control.pin([0, 1, model.bodies[1].vertex_start], velocity=(0.0, 0.1, 0.0))
        body3 = model.body_slice(3)
        stiffness = np.zeros(n)
        stiffness[body3] = 400.0
        control.set_targets(positions=x0, velocities=np.zeros((n, 3)), stiffness=stiffness, damping=5.0)
        floor = ColliderPlane(friction=0.6)
        contacts = 0
        for _ in range(steps):
            solver.step(state, state, control, 2e-4, colliders=[floor])
            contacts += solver.contact_count
        return model, state.positions(), state.velocities(), contacts
''')


def _same_bits(run):
    serial, xs, vs, contacts = run("serial")
    parallel, xp, vp, contacts_parallel = run("parallel")
    assert serial.serial_tets and serial.serial_vertices and serial.serial_sums
    assert not (parallel.serial_tets or parallel.serial_vertices or parallel.serial_sums)
    assert contacts > 0 and contacts == contacts_parallel  # the contact branches ran, in both
    assert np.array_equal(xs, xp), f"positions differ by up to {np.abs(xs - xp).max():.3g} m"
    assert np.array_equal(vs, vp), f"velocities differ by up to {np.abs(vs - vp).max():.3g} m/s"


def test_serial_and_parallel_loops_step_the_same_bits_f64(taichi_f64):
    namespace = {}
    exec(SCENE, namespace)  # noqa: S102 - our own scene source, shared with the f32 subprocess
    _same_bits(namespace["run"])


def test_serial_and_parallel_loops_step_the_same_bits_f32():
    code = ("import sys\nsys.path.insert(0, {root!r})\nfrom fem import backend\n"
            "backend.init(arch='cpu', precision='f32', threads=2)\n").format(root=str(ROOT)) + SCENE + textwrap.dedent('''
        from tests.fem.test_loops import _same_bits
        _same_bits(run)
        print("same bits")
    ''')
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "same bits" in done.stdout, done.stdout[-2000:] + done.stderr[-4000:]


def test_auto_loops_follow_the_measured_handoff(taichi_f64):
    """"auto" runs a loop class serially exactly where its work is below the measured hand-off cost."""
    from fem import backend
    from fem.generators import box_tet_mesh
    from fem.materials import StableNeoHookean
    from fem.model import SUM_LOOP_SECONDS, TET_LOOP_SECONDS, VERTEX_LOOP_SECONDS, ModelBuilder

    handoff = backend.handoff_seconds()
    assert 0.0 <= handoff < 0.01
    builder = ModelBuilder()
    builder.add_body(box_tet_mesh((2, 2, 2), (0.2, 0.2, 0.2)), StableNeoHookean(youngs_modulus=1e5,
                     poisson_ratio=0.3, density=1000.0))
    model = builder.finalize()
    threads = backend.config().threads
    expect = {name: count * seconds * (1 - 1 / threads) < handoff for name, count, seconds in
              (("serial_tets", model.tet_count, TET_LOOP_SECONDS),
               ("serial_vertices", model.vertex_count, VERTEX_LOOP_SECONDS),
               ("serial_sums", model.vertex_count, SUM_LOOP_SECONDS))}
    assert {name: getattr(model, name) for name in expect} == expect
    assert backend.serial_loop(10**9, 1e-9) is False  # a second of work is always worth the threads
    with pytest.raises(ValueError, match="loops"):
        builder.finalize(loops="threads")


def test_auto_runs_a_probed_arena_serially_exactly_where_the_probe_measured_it_faster(taichi_f64, monkeypatch):
    """An arena the hand-off model would give parallel loops is probed (:mod:`fem.solve_probe`): every loop
    class becomes serial exactly where the probe's serial solve was the faster, and an arena above
    PROBE_MAX_TETS keeps the model's choice unprobed."""
    from fem import backend, solve_probe
    from fem.generators import box_tet_mesh
    from fem.materials import StableNeoHookean
    from fem.model import TET_LOOP_SECONDS, ModelBuilder

    builder = ModelBuilder()
    builder.add_body(box_tet_mesh((10, 10, 10), (0.5, 0.5, 0.5)), StableNeoHookean(youngs_modulus=1e5,
                     poisson_ratio=0.3, density=1000.0), damping=0.01)
    assert not backend.serial_loop(6000, TET_LOOP_SECONDS)  # so the 6,000-tet box is probed
    model = builder.finalize()
    assert model.solve_probe is not None
    serial_s, parallel_s = model.solve_probe
    assert 0.0 < serial_s < 0.1 and 0.0 < parallel_s < 0.1  # seconds per probe iteration
    all_serial = model.serial_tets and model.serial_vertices and model.serial_sums
    assert all_serial == (serial_s <= parallel_s)
    monkeypatch.setattr(solve_probe, "PROBE_MAX_TETS", 5000)
    unprobed = builder.finalize()
    assert unprobed.solve_probe is None
    assert unprobed.serial_tets == backend.serial_loop(unprobed.tet_count, TET_LOOP_SECONDS)
