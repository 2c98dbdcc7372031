"""One explicit FEM substep in several implementations, timed in the same run, against this run's floor.

The substep (perf-baselines.md section 2): per tet F = Ds B (B = Dm^-1), first Piola stress P(F), corner forces
-V0 P B^T (columns to corners 1..3, corner 0 gets minus their sum) summed per vertex; then per vertex symplectic
Euler v += dt f / m, x += dt v (no gravity, no ground, no damping). Workload: a 0.5 m box of n^3 Kuhn cubes
(``fem.generators.box_tet_mesh``), E = 1e5 Pa, nu = 0.4, rho = 1000 kg/m^3, dt = 5e-5 s, an initial squash
(x, y, z scaled by 1, 0.8, 1.1) plus noise of 0.1 h, the same start and substep count for every contender.

Contenders, each in its own process (Taichi's precision is per process); a missing one is listed, not fatal:

- ours: ``fem.force_kernels.elastic_vertex_forces`` + a symplectic Euler kernel, for ``StableNeoHookean``
  and ``Corotated`` (Irving 2004), on whichever path ``elastic_tet_forces`` takes (the signed SVD of
  ``fem.backend``; for SNH no SVD, on the CPU the SIMD lanes of ``fem.snh_lane_kernels``; for corotated, on
  the CPU, F, the lane SVD and the stresses fused on lanes, ``fem.corotated_lane_kernels``);
- numpy: a vectorised twin written here, one thread (F-form SNH, ``np.linalg.svd`` for corotated,
  ``np.bincount`` scatter);
- Newton ``SolverSemiImplicit`` on Warp's CPU device (one thread), ``add_soft_mesh`` on the same vertices and
  tets, Lame parameters of (E, nu), no triangles, contacts or ground;
- Genesis explicit FEM (stable neo-Hookean) on the same tets, its own per-tet-mass scheme, 2 threads.

Peers install into their own venv (``make bench-peers``: the ``bench`` extra of pyproject.toml into
``.venv-bench``, about 4.9 GB) and this file runs from it; from the project venv their rows read "not
installed".

A correctness check runs first in every process: 50 substeps on the 10k mesh from the same start, then
max |x - x_numpy| [m] against a numpy twin of the same scheme and parameters (and of ours where they differ).
Timing: median of 5 repetitions of >= 1 s each (many substeps each), wall clock, with the CPU share other
processes took meanwhile. The floor is the slower of ~84 B/tet (64 + 112 V/T, two-pass traffic,
perf-baselines.md section 3) at this run's numpy copy bandwidth and the flops per tet (1377 for an SVD model,
207 for SNH without SVD) at the f32 FMA rate of ``bench/floor.py`` (Taichi 16-wide vectors), both measured now.

    python bench/peers.py [--sizes 10k,100k] [--precision f32] [--threads 2] [--only ours,numpy,newton,genesis]
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

SIZES = {"10k": 12, "100k": 26, "1M": 55}  # cubes per side -> 10,368 / 105,456 / 998,250 tets
BOX = 0.5  # [m]
YOUNGS, POISSON, DENSITY, DT = 1e5, 0.4, 1000.0, 5e-5
CHECK_SIZE, CHECK_STEPS = "10k", 50
REPEATS, MIN_SECONDS = 5, 1.0
CONTENDERS = ("ours", "numpy", "newton", "genesis")
FLOPS_PER_TET = {"svd": 1377, "snh": 207}  # perf-baselines.md section 3 (f32 LLVM IR counts; f64 SVD 1957)


# -- shared set-up ------------------------------------------------------------------------------------------

def _workload(cells):
    """(mesh, x0): the Kuhn box of ``cells``^3 cubes and its squashed, noisy start [m], shape (V, 3)."""
    from fem.generators import box_tet_mesh

    mesh = box_tet_mesh((cells,) * 3, (BOX, BOX, BOX), name=f"box{cells}")
    rng = np.random.default_rng(0)
    x0 = mesh.vertices * np.array([1.0, 0.8, 1.1]) + 0.1 * BOX / cells * rng.standard_normal(mesh.vertices.shape)
    return mesh, x0


def _lame():
    from fem.materials import lame_parameters

    return lame_parameters(YOUNGS, POISSON)


def _snh_remap(mu, lam):
    """(mu', lam') of fem.materials.StableNeoHookean: Smith 2018's remap to linear elasticity at F = I."""
    return 4.0 * mu / 3.0, lam + 5.0 * mu / 6.0


def _cpu_counters():
    """(machine busy CPU seconds, this process's CPU seconds) now."""
    with open("/proc/stat") as stat:
        ticks = [int(v) for v in stat.readline().split()[1:]]
    busy = (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")  # minus idle and iowait
    own = resource.getrusage(resource.RUSAGE_SELF)
    return busy, own.ru_utime + own.ru_stime


def _time_substeps(substep, sync=lambda: None):
    """Seconds per substep of ``substep``: median over REPEATS repetitions of >= MIN_SECONDS each.

    Returns a dict with the median, min and max [s/substep], substeps per repetition, this process's CPU
    seconds per wall second (median) and the share of the machine other processes used (median).
    """
    substep()
    sync()  # compile and warm up
    count, elapsed = 1, 0.0
    while elapsed < 0.2:  # calibrate the repetition length
        start = time.perf_counter()
        for _ in range(count):
            substep()
        sync()
        elapsed = time.perf_counter() - start
        count *= 2 if elapsed < 0.2 else 1
    per_rep = max(1, int(np.ceil(MIN_SECONDS * count / elapsed)))
    times, cpu_ratio, others = [], [], []
    cores = os.cpu_count() or 1
    for _ in range(REPEATS):
        busy0, own0 = _cpu_counters()
        start = time.perf_counter()
        for _ in range(per_rep):
            substep()
        sync()
        wall = time.perf_counter() - start
        busy1, own1 = _cpu_counters()
        times.append(wall / per_rep)
        cpu_ratio.append((own1 - own0) / wall)
        others.append(max(0.0, (busy1 - busy0) - (own1 - own0)) / (wall * cores))
    return {"s": statistics.median(times), "s_min": min(times), "s_max": max(times), "per_rep": per_rep,
            "cpu_per_wall": statistics.median(cpu_ratio), "others": statistics.median(others)}


def _sizes_to_build(sizes):
    return [CHECK_SIZE] + [s for s in sizes if s != CHECK_SIZE]


def _emit(rows):
    print(json.dumps(rows), flush=True)


# -- ours: the project's kernels ----------------------------------------------------------------------------

def _worker_ours(args):
    from fem import backend

    config = backend.init(arch="cpu", precision=args.precision, threads=args.threads)
    import taichi as ti

    from fem import force_kernels as fk
    from fem.materials import Corotated, StableNeoHookean
    from fem.model import ModelBuilder

    @ti.kernel
    def symplectic_euler(x: ti.template(), v: ti.template(), f: ti.template(), m: ti.template(), dt: float):
        for i in x:
            v[i] += dt * f[i] / m[i]
            x[i] += dt * v[i]

    rows = []
    for material_label, material in (("snh", StableNeoHookean), ("svd", Corotated)):
        for size in _sizes_to_build(args.sizes):
            mesh, x0 = _workload(SIZES[size])
            builder = ModelBuilder()
            builder.add_body(mesh, material(youngs_modulus=YOUNGS, poisson_ratio=POISSON, density=DENSITY),
                             damping=0.0, positions=x0)
            model = builder.finalize()
            state, control = model.state(), model.control()
            tet_u, tet_v = (ti.Matrix.field(3, 3, float, model.tet_count) for _ in range(2))
            tet_force = ti.Vector.field(3, float, (model.tet_count, 4))
            force = ti.Vector.field(3, float, model.vertex_count)

            def substep():
                fk.elastic_vertex_forces(model, control, state.x, tet_u, tet_v, tet_force, force)
                symplectic_euler(state.x, state.v, force, model.vertex_mass, DT)

            if size == CHECK_SIZE:
                for _ in range(CHECK_STEPS):
                    substep()
                np.save(os.path.join(args.check_dir, f"ours-{material_label}.npy"), state.positions())
                state.set(positions=x0, velocities=np.zeros_like(x0))
            if size in args.sizes:
                timing = _time_substeps(substep, ti.sync)
                rows.append({"contender": "ours", "material": material_label, "size": size,
                             "tets": model.tet_count, "vertices": model.vertex_count, "threads": args.threads,
                             "precision": args.precision,
                             # a Model whose materials need no SVD may skip it (fem.force_kernels, newer trees);
                             # on newer trees still, corotated tets take the SVD fused on lanes (fem.lanes)
                             "svd": ("lanes" if getattr(model, "lanes", None) is not None else "none")
                             if not getattr(model, "needs_svd", True) else
                             "fused lanes" if getattr(model, "lanes", None) is not None else config.svd,
                             **timing})
                print(f"  ours {material_label} {size}: {timing['s'] * 1e3:.2f} ms/substep", file=sys.stderr,
                      flush=True)
    _emit(rows)


# -- numpy: the vectorised twin -----------------------------------------------------------------------------

def _cross(a, b):
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def snh_stress(F, mu_s, lam_s):
    """Stable neo-Hookean P [Pa] of F (T, 3, 3) in Smith 2018's own parameters mu_s, lam_s and
    alpha = 1 + 3 mu_s / (4 lam_s): P = mu_s (1 - 1 / (I_C + 1)) F + lam_s (J - alpha) cof F.

    With (mu_s, lam_s) = (mu', lam') of :class:`fem.materials.StableNeoHookean` this is our P (the
    U diag(P_hat) V^T of fem/material_kernels.py, as U diag(sigma) V^T = F and U diag(dJ) V^T = cof F for the
    signed SVD); with the raw Lame parameters it is Newton's (kernels_particle.eval_tetrahedra).
    """
    alpha = 1.0 + 0.75 * mu_s / lam_s
    f0, f1, f2 = F[:, :, 0], F[:, :, 1], F[:, :, 2]
    cof = np.stack([_cross(f1, f2), _cross(f2, f0), _cross(f0, f1)], axis=2)
    J = np.einsum("ti,ti->t", f0, cof[:, :, 0])
    ic = np.einsum("tij,tij->t", F, F)
    return (mu_s * (1.0 - 1.0 / (ic + 1.0)))[:, None, None] * F + (lam_s * (J - alpha))[:, None, None] * cof


def corotated_stress(F, mu, lam):
    """Corotated P [Pa] (Irving 2004, PhysBAM COROTATED): U (2 mu (sigma - 1) + lam tr(sigma - 1)) V^T with the
    signed SVD (rotations U, V; the sign of det F on the smallest stretch), = 2 mu (F - R) + lam tr(S - I) R."""
    U, sigma, Vh = np.linalg.svd(F)
    flip_u = np.where(np.linalg.det(U) < 0.0, -1.0, 1.0).astype(F.dtype)
    flip_v = np.where(np.linalg.det(Vh) < 0.0, -1.0, 1.0).astype(F.dtype)
    U[:, :, 2] *= flip_u[:, None]
    Vh[:, 2, :] *= flip_v[:, None]
    sigma[:, 2] *= flip_u * flip_v
    R = U @ Vh
    trace = sigma.sum(axis=1) - 3.0
    return 2.0 * mu * (F - R) + (lam * trace)[:, None, None] * R


def numpy_stepper(mesh, x0, dtype, stress, *, tet_mass=False):
    """A substep closure over (x, v) state for P = ``stress(F)``; returns (substep, x, v).

    tet_mass: divide each tet's corner forces by that tet's mass rho V0 instead of dividing the summed vertex
    force by the lumped vertex mass (what Genesis's explicit FEM does; the check only)."""
    tets = mesh.tets.astype(np.intp)
    flat = tets.ravel()
    B = mesh.rest_inverse.astype(dtype)
    Bt = np.ascontiguousarray(np.swapaxes(B, 1, 2))
    volume = mesh.rest_volumes.astype(dtype)
    mass = mesh.vertex_masses(DENSITY).astype(dtype)[:, None]
    if tet_mass:
        mass = np.ones_like(mass)
        volume = np.full_like(volume, 1.0 / DENSITY)  # -V0 P B^T / (rho V0)
    V = mesh.vertex_count
    x = x0.astype(dtype)
    v = np.zeros_like(x)
    f = np.empty_like(x)
    corner = np.empty((mesh.tet_count, 4, 3), dtype)
    dt = dtype(DT)

    def substep():
        xs = x[tets]
        F = np.swapaxes(xs[:, 1:, :] - xs[:, :1, :], 1, 2) @ B
        H = (-volume[:, None, None] * stress(F)) @ Bt
        corner[:, 1:, :] = np.swapaxes(H, 1, 2)
        corner[:, 0, :] = -H.sum(axis=2)
        for c in range(3):
            f[:, c] = np.bincount(flat, weights=corner[:, :, c].ravel(), minlength=V)
        v[...] += dt * f / mass
        x[...] += dt * v

    return substep, x, v


def _worker_numpy(args):
    dtype = np.float32 if args.precision == "f32" else np.float64
    mu, lam = _lame()
    mu_s, lam_s = _snh_remap(mu, lam)
    variants = {"snh": lambda F: snh_stress(F, dtype(mu_s), dtype(lam_s)),
                "svd": lambda F: corotated_stress(F, dtype(mu), dtype(lam)),
                # the check only: SNH with the raw Lame parameters, as Newton reads them
                "snh-raw": lambda F: snh_stress(F, dtype(mu), dtype(lam))}
    tet_mass = {"snh-raw-tetmass": "snh-raw"}  # the check only: Genesis's per-tet mass
    rows = []
    for size in _sizes_to_build(args.sizes):
        mesh, x0 = _workload(SIZES[size])
        for label in (*variants, *tet_mass):
            stress = variants[tet_mass.get(label, label)]
            if size == CHECK_SIZE:
                substep, x, _ = numpy_stepper(mesh, x0, dtype, stress, tet_mass=label in tet_mass)
                for _ in range(CHECK_STEPS):
                    substep()
                np.save(os.path.join(args.check_dir, f"numpy-{label}.npy"), x.astype(np.float64))
                np.save(os.path.join(args.check_dir, "x0.npy"), x0)
            if size in args.sizes and label in ("snh", "svd"):
                substep, _, _ = numpy_stepper(mesh, x0, dtype, stress)
                timing = _time_substeps(substep)
                rows.append({"contender": "numpy", "material": label, "size": size, "tets": mesh.tet_count,
                             "vertices": mesh.vertex_count, "threads": 1, "precision": args.precision,
                             **timing})
                print(f"  numpy {label} {size}: {timing['s'] * 1e3:.2f} ms/substep", file=sys.stderr,
                      flush=True)
    _emit(rows)


# -- Newton (warp-lang): SolverSemiImplicit on the CPU ------------------------------------------------------

def _worker_newton(args):
    import newton
    import warp as wp

    wp.config.quiet = True
    mu, lam = _lame()
    variants = {"snh": (mu, lam), "snh-remap": _snh_remap(mu, lam)}  # the second for the check only
    rows = []
    for size in _sizes_to_build(args.sizes):
        mesh, x0 = _workload(SIZES[size])
        for label, (k_mu, k_lambda) in variants.items():
            if label != "snh" and size != CHECK_SIZE:
                continue
            builder = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
            started = time.perf_counter()
            builder.add_soft_mesh(pos=(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=(0.0, 0.0, 0.0),
                                  vertices=mesh.vertices, indices=mesh.tets.ravel(), density=DENSITY,
                                  k_mu=k_mu, k_lambda=k_lambda, k_damp=0.0, add_surface_mesh_edges=False)
            model = builder.finalize(device="cpu")
            build_s = time.perf_counter() - started
            if model.tet_count != mesh.tet_count:
                raise RuntimeError(f"newton kept {model.tet_count} of {mesh.tet_count} tets")
            # add_soft_mesh also makes the surface triangles (zero stiffness, for collisions) and a particle
            # hash grid; neither is part of the substep measured here, so their passes are switched off.
            model.tri_count = 0
            model.particle_grid = None
            solver = newton.solvers.SolverSemiImplicit(model, enable_tri_contact=False)
            states = [model.state(), model.state()]
            control = model.control()
            states[0].particle_q.assign(x0.astype(np.float32))
            states[0].particle_qd.zero_()

            def substep():
                states[0].clear_forces()
                solver.step(states[0], states[1], control, None, DT)
                states.reverse()

            if size == CHECK_SIZE:
                for _ in range(CHECK_STEPS):
                    substep()
                np.save(os.path.join(args.check_dir, f"newton-{label}.npy"),
                        states[0].particle_q.numpy().astype(np.float64))
                states[0].particle_q.assign(x0.astype(np.float32))
                states[0].particle_qd.zero_()
            if size in args.sizes and label == "snh":
                timing = _time_substeps(substep, wp.synchronize)
                rows.append({"contender": "newton", "material": "snh", "size": size, "tets": model.tet_count,
                             "vertices": model.particle_count, "threads": 1, "precision": "f32",
                             "build_s": build_s, "version": newton.__version__, "warp": wp.__version__,
                             **timing})
                print(f"  newton snh {size}: {timing['s'] * 1e3:.2f} ms/substep", file=sys.stderr, flush=True)
    _emit(rows)


# -- Genesis ------------------------------------------------------------------------------------------------

def _worker_genesis(args):
    import genesis as gs
    import torch
    from genesis.engine.entities.fem_entity import FEMEntity

    gs.init(backend=gs.cpu, precision="32" if args.precision == "f32" else "64", logging_level="warning")
    meshes = {}

    def sample_ours(entity):
        # Genesis tetrahedralises every FEM entity with tetgen in FEMEntity.sample(); swap in our Kuhn tets
        # (instantiate() is Genesis's own "init from vertices and elements") so every contender has one mesh.
        # Genesis wants det[x0 - x3, x1 - x3, x2 - x3] < 0, which is our positive orientation.
        tetgen_sample(entity)
        entity.instantiate(*meshes["current"])

    tetgen_sample, FEMEntity.sample = FEMEntity.sample, sample_ours
    rows = []
    for size in _sizes_to_build(args.sizes):
        mesh, x0 = _workload(SIZES[size])
        meshes["current"] = (mesh.vertices, mesh.tets)
        started = time.perf_counter()
        scene = gs.Scene(sim_options=gs.options.SimOptions(dt=DT, substeps=1, gravity=(0.0, 0.0, 0.0)),
                         # floor_height: Genesis's FEM floor defaults to z = 0, where the noisy bottom face is
                         fem_options=gs.options.FEMOptions(use_implicit_solver=False, damping=0.0,
                                                           floor_height=-1e3),
                         show_viewer=False)
        entity = scene.add_entity(morph=gs.morphs.Box(pos=(0.5 * BOX,) * 3, size=(BOX,) * 3),
                                  material=gs.materials.FEM.Elastic(E=YOUNGS, nu=POISSON, rho=DENSITY,
                                                                    model="stable_neohookean"))
        scene.build()
        build_s = time.perf_counter() - started
        if entity.n_elements != mesh.tet_count:
            raise RuntimeError(f"genesis has {entity.n_elements} tets, expected {mesh.tet_count}")
        start = torch.tensor(x0, dtype=torch.float32 if args.precision == "f32" else torch.float64)
        entity.set_position(start)
        if size == CHECK_SIZE:
            for _ in range(CHECK_STEPS):
                scene.step()
            np.save(os.path.join(args.check_dir, "genesis-snh.npy"),
                    entity.get_state().pos[0].cpu().numpy().astype(np.float64))
            entity.set_position(start)
            entity.set_velocity(torch.zeros_like(start))
        if size in args.sizes:
            timing = _time_substeps(scene.step)
            rows.append({"contender": "genesis", "material": "snh", "size": size, "tets": entity.n_elements,
                         "vertices": entity.n_vertices, "threads": int(os.environ.get("QD_NUM_THREADS", "1")),
                         "precision": args.precision, "build_s": build_s, "version": gs.__version__, **timing})
            print(f"  genesis snh {size}: {timing['s'] * 1e3:.2f} ms/substep", file=sys.stderr, flush=True)
        scene.destroy()
    _emit(rows)


# -- driver -------------------------------------------------------------------------------------------------

WORKERS = {"ours": _worker_ours, "numpy": _worker_numpy, "newton": _worker_newton, "genesis": _worker_genesis}
PEER_MODULES = {"newton": ("newton", "warp"), "genesis": ("genesis", "torch")}


def _missing(contender):
    """Why ``contender`` cannot run in this interpreter, or None."""
    import importlib.util

    for module in PEER_MODULES.get(contender, ()):
        if importlib.util.find_spec(module) is None:
            return f"not installed: no module {module!r} in this interpreter (`make bench-peers` installs the " \
                   "bench extra into .venv-bench and runs this bench from there)"
    return None


def _run_worker(contender, args, check_dir):
    env = dict(os.environ)
    if contender == "numpy":
        env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if contender == "genesis":
        env["QD_NUM_THREADS"] = str(args.threads)  # Genesis defaults its CPU backend to one thread
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", contender, "--sizes", ",".join(args.sizes),
           "--precision", args.precision, "--threads", str(args.threads), "--check-dir", check_dir]
    started = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    sys.stderr.write(done.stderr if done.returncode else "".join(
        line + "\n" for line in done.stderr.splitlines() if line.startswith("  ")))
    if done.returncode:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        return None, f"failed: {tail[0][:200]}"
    print(f"  ({contender}: {time.perf_counter() - started:.0f} s in all)", file=sys.stderr, flush=True)
    return json.loads(done.stdout.strip().splitlines()[-1]), None


def _floor_rate(row, ceilings):
    from floor import floor_rate

    wide = 2 if row["precision"] == "f64" else 1
    ratio = row["vertices"] / row["tets"]
    bytes_per_tet = 16 + wide * 48 + wide * 112 * ratio  # perf-baselines.md 3: two-pass traffic
    flops = FLOPS_PER_TET["snh" if row["material"] == "snh" else "svd"]
    if wide == 2 and row["material"] != "snh":
        flops = 1957
    return floor_rate(bytes_per_tet, flops, {"copy": ceilings["copy"], "fma": ceilings["fma"] / wide}), \
        bytes_per_tet, flops


def _copy_bandwidth(threads):
    """numpy copyto of 256 MiB [GB/s], read + write counted: the better of one call and ``threads`` halves on
    Python threads (bench/floor.py's way), median of 5 each."""
    import floor

    n = floor.COPY_BYTES // 4
    source, target = np.ones(n, np.float32), np.zeros(n, np.float32)
    one = 2 * floor.COPY_BYTES / floor._median_seconds(lambda: np.copyto(target, source), REPEATS) / 1e9
    return max(one, floor.numpy_copy(threads, REPEATS)), one


def _ceilings(threads):
    """{"copy": GB/s, "copy_1thread": GB/s, "fma": f32 GFLOP/s} measured now (the FMA in its own process: it
    needs real_matrix_scalarize=False)."""
    copy, copy_one = _copy_bandwidth(threads)
    out = subprocess.run([sys.executable, os.path.join(os.path.dirname(os.path.abspath(__file__)), "floor.py"),
                          "--one", "fma", "--threads", str(threads), "--repeat", str(REPEATS)],
                         capture_output=True, text=True, check=True)
    return {"copy": copy, "copy_1thread": copy_one, "fma": json.loads(out.stdout.strip().splitlines()[-1])}


def _check_lines(check_dir):
    def load(name):
        path = os.path.join(check_dir, f"{name}.npy")
        return np.load(path) if os.path.exists(path) else None

    x0 = load("x0")
    pairs = [("ours-snh", "numpy-snh", "ours SNH vs numpy SNH"),
             ("ours-svd", "numpy-svd", "ours corotated vs numpy corotated"),
             ("newton-snh", "numpy-snh", "Newton SNH (raw Lame mu, lam) vs numpy SNH as ours (mu', lam')"),
             ("newton-snh", "numpy-snh-raw", "Newton SNH (raw Lame) vs numpy SNH with the raw Lame too"),
             ("newton-snh-remap", "numpy-snh", "Newton SNH given mu', lam' vs numpy SNH as ours"),
             ("genesis-snh", "numpy-snh", "Genesis SNH vs numpy SNH as ours"),
             ("genesis-snh", "numpy-snh-raw-tetmass",
              "Genesis SNH vs numpy SNH with the raw Lame and per-tet mass (Genesis's scheme)")]
    lines, results = [], {}
    for a, b, what in pairs:
        xa, xb = load(a), load(b)
        if xa is None or xb is None or x0 is None:
            lines.append(f"- {what}: not run")
            continue
        diff = float(np.abs(xa - xb).max())
        moved = float(np.abs(xb - x0).max())
        results[f"{a} - {b}"] = diff
        lines.append(f"- {what}: max |dx| = {diff:.2e} m (the motion itself: max |x - x0| = {moved:.2e} m)")
    return lines, results


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10k,100k")
    parser.add_argument("--precision", default="f32", choices=("f32", "f64"))
    parser.add_argument("--threads", type=int, default=2, help="Taichi CPU threads (ours)")
    parser.add_argument("--only", default=",".join(CONTENDERS))
    parser.add_argument("--worker", choices=CONTENDERS, help=argparse.SUPPRESS)
    parser.add_argument("--check-dir", help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.sizes = [s for s in args.sizes.split(",") if s]
    unknown = [s for s in args.sizes if s not in SIZES]
    if unknown:
        parser.error(f"--sizes: unknown {unknown}, expected some of {list(SIZES)}")
    if args.worker:
        WORKERS[args.worker](args)
        return
    contenders = [c for c in args.only.split(",") if c]
    if any(c not in CONTENDERS for c in contenders):
        parser.error(f"--only: expected some of {list(CONTENDERS)}, got {contenders}")
    load_before = os.getloadavg()
    ceilings = _ceilings(args.threads)
    rows, status = [], {}
    with tempfile.TemporaryDirectory(prefix="peers-") as check_dir:
        for contender in contenders:
            why = _missing(contender)
            if why is None:
                got, why = _run_worker(contender, args, check_dir)
                rows.extend(got or [])
            status[contender] = why
        check_lines, check = _check_lines(check_dir)
    load_after = os.getloadavg()
    _report(args, rows, status, ceilings, check_lines, check, load_before, load_after)


def _report(args, rows, status, ceilings, check_lines, check, load_before, load_after):
    from floor import vector_isa

    ours = {(r["material"], r["size"]): r["tets"] / r["s"] for r in rows if r["contender"] == "ours"}
    names = {"ours": "ours (Taichi, fem.force_kernels)", "numpy": "numpy, vectorised",
             "newton": "Newton SolverSemiImplicit (Warp CPU)", "genesis": "Genesis explicit FEM [3]"}
    materials = {"snh": "stable neo-Hookean [2]", "svd": "corotated (Irving 2004), SVD [1]"}
    print(f"\nExplicit FEM substep, {args.precision}, {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, "
          f"load average {load_before[0]:.2f} before / {load_after[0]:.2f} after")
    print("| contender | material | threads | tets | ms/substep | M tet-substeps/s | ours / contender "
          "| share of floor | cpu-norm M tet-substeps/s | others' CPU |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        rate = r["tets"] / r["s"]
        floor, r["floor_bytes_per_tet"], r["floor_flops_per_tet"] = _floor_rate(r, ceilings)
        r["floor_rate"], r["rate"] = floor, rate
        mine = ours.get((r["material"], r["size"]))
        ratio = f"{mine / rate:.2f}" if mine else "-"
        threads = f"{r['threads']}" + (" (Warp CPU runs serially)" if r["contender"] == "newton" else "")
        r["cpu_norm_rate"] = rate * r["threads"] / max(r["cpu_per_wall"], 1e-9)
        name = names[r["contender"]] + (f" ({r['precision']} only)" if r["precision"] != args.precision else "")
        print(f"| {name} | {materials[r['material']]} | {threads} | {r['tets']:,} "
              f"| {r['s'] * 1e3:.3f} | {rate / 1e6:.2f} | {ratio} | 1/{floor / rate:.0f} "
              f"| {r['cpu_norm_rate'] / 1e6:.2f} | {r['others']:.0%} |")
    for contender, why in status.items():
        if why:
            print(f"| {names[contender]} | - | - | - | - | - | - | - | - | {why} |")
    print(f"\nFloor, this run: numpy copy {ceilings['copy']:.1f} GB/s (256 MiB, read + write; one thread "
          f"{ceilings['copy_1thread']:.1f}), f32 FMA "
          f"{ceilings['fma']:.0f} GFLOP/s (bench/floor.py, Taichi 16-wide vectors, this CPU's widest "
          f"vector extension {vector_isa()}; perf-baselines.md's AVX-512 machine peaked at 364); "
          f"floor = min(copy / (64 + 112 V/T) B, FMA / flops), flops per tet "
          f"{FLOPS_PER_TET['svd']} with an SVD, {FLOPS_PER_TET['snh']} for SNH (which needs none).")
    print(f"\nCorrectness, {CHECK_STEPS} substeps on the {CHECK_SIZE} mesh from the same start:")
    print("\n".join(check_lines))
    ours_svd = sorted({r["svd"] for r in rows if r["contender"] == "ours" and r["material"] == "svd"})
    print("\n[1] Irving 2004 corotated, P_hat = 2 mu (sigma - 1) + lam tr(sigma - 1): the volume term is linear in "
          "the stretches, not fixed-corotated's lam (J - 1) J F^-T (Stomakhin 2012) that perf-baselines.md "
          f"section 2 timed; same SVD, different stress. Ours took the SVD as: {', '.join(ours_svd) or '-'} "
          "(\"fused lanes\": F, the SVD, the stresses and the corner forces in one SIMD-lane pass, "
          "fem.corotated_lane_kernels).")
    ours_snh = sorted({r["svd"] for r in rows if r["contender"] == "ours" and r["material"] == "snh"})
    how = {(): "(not run)", ("none",): "without an SVD (F-form)",
           ("lanes",): "without an SVD (F-form), on SIMD lanes (fem.snh_lane_kernels)"}.get(
        tuple(ours_snh), f"through the signed SVD ({', '.join(ours_snh)})")
    print(f"[2] SNH: ours evaluated it {how} in this run; numpy, Newton and Genesis evaluate it from F (no "
          "SVD). Newton and Genesis read their Lame "
          "pair (mu, lam of E, nu here) as Smith 2018's own parameters, alpha = 1 + 3 mu / (4 lam); ours remaps "
          "to mu' = 4 mu / 3, lam' = lam + 5 mu / 6 first (exact linear elasticity at F = I), so theirs is a "
          "different, softer material; Newton given mu', lam' is the same one (check above). Timings do not "
          "depend on the parameters.")
    print("[3] Genesis's explicit FEM divides each tet's corner forces by that tet's own mass rho V0 "
          "(fem_solver.compute_vel), not the summed force by the lumped vertex mass: a different discretisation "
          "(about 6x the acceleration of an interior vertex), checked against a numpy twin of that scheme. It runs "
          "on our tets (FEMEntity.sample swapped for instantiate(our vertices, tets)), its floor moved out of "
          "the way, QD_NUM_THREADS = --threads (its CPU default is 1).")
    print("Threads: Warp (Newton) runs CPU kernels serially; numpy is one thread. cpu-norm = rate x threads / "
          "(CPU seconds per wall second of the process): the rate on dedicated cores, valid where idle threads "
          "sleep; others' CPU = share of the machine other processes used during the timed repetitions "
          "(/proc/stat). Taichi 2-thread rows are halved in wall time when another job holds a core.")
    print(json.dumps({"precision": args.precision, "sizes": args.sizes, "load_average": [load_before, load_after],
                      "ceilings": ceilings, "check_max_abs_dx_m": check, "status": status, "rows": rows}))


if __name__ == "__main__":
    main()
