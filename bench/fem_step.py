"""FEM substep throughput: the Taichi step against the vectorised numpy twin, measured in the same run.

Prints one table: tet-substeps per second at about 10k, 100k and 1M tets, float32 and float64, for
``fem.Solver.step`` with each 3x3 SVD of ``--svd`` (the SIMD-lane SVD and/or ``ti.svd``, see
``fem.backend.init``; each in its own process), wall-clock and cpu-norm (work over this process's CPU seconds
per thread), the time of one elastic force pass (F, SVD, stresses, corner forces), and for
``fem.reference.ReferenceArena.step`` (the same Newmark step, numpy, one thread of Python plus whatever BLAS
does), with their ratio, the damping-CG iterations per substep, and this machine's memory-copy bandwidth and
3x3 SVD rates measured in the same run (the floor the step is aimed at).

Workload: an n^3-cube box of Kuhn tets (0.5 m), spline-hardening corotated flesh (E = 1e5 Pa, nu = 0.3),
Green damping k_R = 0.002 s, no gravity, an initial squash plus noise so the SVDs are non-trivial,
dt = 0.5 of the CFL limit. Each precision runs in its own process (Taichi's precision is per process).

    python bench/fem_step.py [--sizes 10k,100k,1M] [--precisions f32,f64] [--svd lanes,scalar] [--threads N]
                             [--arch cpu|cuda]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

SIZES = {"10k": 12, "100k": 26, "1M": 55}  # cubes per side -> 10,368 / 105,456 / 998,250 tets
MIN_SECONDS = 1.0


def _workload(cells):
    from fem.generators import box_tet_mesh
    from fem.materials import HardeningCorotated

    mesh = box_tet_mesh((cells,) * 3, (0.5, 0.5, 0.5), name=f"box{cells}")
    material = HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0)
    rng = np.random.default_rng(0)
    x0 = mesh.vertices * np.array([1.0, 0.8, 1.1]) + 0.1 * 0.5 / cells * rng.standard_normal(mesh.vertices.shape)
    v0 = 0.01 * rng.standard_normal(mesh.vertices.shape)
    return mesh, material, x0, v0


def _time(fn, min_seconds, with_cpu=False):
    """Median seconds per call of ``fn`` over repetitions lasting at least ``min_seconds`` in total; with
    ``with_cpu``, also the median CPU seconds of this process per call (all its threads)."""
    fn()  # warm-up (compilation)
    times, cpus = [], []
    start = time.perf_counter()
    while time.perf_counter() - start < min_seconds or len(times) < 3:
        c, t = time.process_time(), time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    if with_cpu:
        return float(np.median(times)), float(np.median(cpus))
    return float(np.median(times))


def _worker(precision, svd, sizes, threads, numpy_max, arch="cpu"):
    from fem import backend

    # "default": whatever backend.init picks (also runs trees from before the svd option existed).
    config = backend.init(arch=arch, precision=precision, threads=threads,
                          **({} if svd == "default" else {"svd": svd}))
    svd = getattr(config, "svd", "scalar")
    used_threads = threads or os.cpu_count() or 1
    import taichi as ti

    from fem import force_kernels as fk
    from fem.model import ModelBuilder
    from fem.reference import ReferenceArena, ReferenceBody
    from fem.solver import Solver

    rows = []
    for label in sizes:
        mesh, material, x0, v0 = _workload(SIZES[label])
        builder = ModelBuilder()
        builder.add_body(mesh, material, damping=0.002, positions=x0)
        model = builder.finalize()
        solver = Solver(model, gravity=(0.0, 0.0, 0.0))
        state, control = model.state(), model.control()
        state.set(velocities=v0)
        dt = 0.5 * model.cfl_dt

        def taichi_step():
            solver.step(state, state, control, dt)
            ti.sync()

        seconds, cpu_seconds = _time(taichi_step, MIN_SECONDS, with_cpu=True)
        iterations = sum(solver.last_cg_iterations)
        tet_u, tet_v = (ti.Matrix.field(3, 3, float, mesh.tet_count) for _ in range(2))
        tet_force = ti.Vector.field(3, float, (mesh.tet_count, 4))

        def elastic_pass():
            fk.elastic_tet_forces(model, control, state.x, tet_u, tet_v, tet_force)
            ti.sync()

        elastic_s, elastic_cpu_s = _time(elastic_pass, 0.5 * MIN_SECONDS, with_cpu=True)
        row = {"size": label, "tets": mesh.tet_count, "precision": precision, "svd": svd, "taichi_s": seconds,
               "taichi_cpu_norm_s": cpu_seconds / used_threads, "elastic_s": elastic_s,
               "elastic_cpu_norm_s": elastic_cpu_s / used_threads, "cg_iterations": iterations, "numpy_s": None}
        if mesh.tet_count <= numpy_max:
            dtype = np.float32 if precision == "f32" else np.float64
            ref = ReferenceArena([ReferenceBody(mesh, material, 0.002, "green")], gravity=(0.0, 0.0, 0.0),
                                 dtype=dtype)
            xs = [ref.rest_positions * 0 + x0.astype(dtype)]
            vs = [v0.astype(dtype)]

            def numpy_step():
                xs[0], vs[0] = ref.step(xs[0], vs[0], dt)

            row["numpy_s"] = _time(numpy_step, MIN_SECONDS)
        rows.append(row)
        print(f"  {precision} {svd} {label}: taichi {seconds * 1e3:.1f} ms/substep", file=sys.stderr,
              flush=True)
    rows.append({"floor": True, "precision": precision, "svd": svd, **_floor(precision)})
    print(json.dumps(rows))


def _floor(precision):
    """Memory-copy bandwidth (numpy, 256 MiB) and 3x3 SVD rates (ti.svd in a kernel; numpy), this run."""
    import taichi as ti

    from fem import backend

    n_bytes = 256 * 2 ** 20
    a = np.ones(n_bytes // 8)
    b = np.empty_like(a)
    copy_s = _time(lambda: np.copyto(b, a), 0.5)
    count = 1 << 20
    F = ti.Matrix.field(3, 3, float, count)
    S = ti.Vector.field(3, float, count)
    F.from_numpy(backend.to_real(np.eye(3) + 0.3 * np.random.default_rng(1).standard_normal((count, 3, 3))))

    @ti.kernel
    def svd_all():
        for i in F:
            _, sig, _ = ti.svd(F[i], backend.real)
            S[i] = ti.Vector([sig[0, 0], sig[1, 1], sig[2, 2]])

    def run():
        svd_all()
        ti.sync()

    svd_s = _time(run, 0.5)
    small = F.to_numpy()[: 1 << 17]
    np_svd_s = _time(lambda: np.linalg.svd(small), 0.5)
    return {"copy_gbs": 2 * n_bytes / copy_s / 1e9, "ti_svd_per_s": count / svd_s,
            "np_svd_per_s": len(small) / np_svd_s}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10k,100k,1M")
    parser.add_argument("--precisions", default="f32,f64")
    parser.add_argument("--svd", default="lanes,scalar",
                        help="3x3 SVDs to run (lanes, scalar, default), each in its own process")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--arch", choices=("cpu", "cuda"), default="cpu",
                        help="Taichi backend (cuda: use --svd scalar, the only SVD there)")
    parser.add_argument("--numpy-max-tets", type=int, default=1_100_000,
                        help="skip the numpy twin above this many tets")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--worker-svd", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    sizes = [s for s in args.sizes.split(",") if s]
    unknown = [s for s in sizes if s not in SIZES]
    if unknown:
        parser.error(f"--sizes: unknown {unknown}, expected some of {list(SIZES)}")
    if args.worker:
        _worker(args.worker, args.worker_svd, sizes, args.threads, args.numpy_max_tets, args.arch)
        return
    rows = []
    for precision in args.precisions.split(","):
        for svd in args.svd.split(","):
            cmd = [sys.executable, os.path.abspath(__file__), "--worker", precision, "--worker-svd", svd,
                   "--sizes", ",".join(sizes), "--numpy-max-tets", str(args.numpy_max_tets), "--arch", args.arch]
            if args.threads:
                cmd += ["--threads", str(args.threads)]
            out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
            rows.extend(json.loads(out.strip().splitlines()[-1]))
    print(f"\nFEM substep, {args.arch}, {os.cpu_count()} CPU threads available, {time.strftime('%Y-%m-%d')}")
    print("cpu-norm: work over this process's CPU seconds per thread (the rate on dedicated cores; it holds up "
          "when other jobs time-slice the machine, and reads high where a thread idles during launches)")
    print("| tets | prec | svd | Taichi ms/substep | Taichi M tet-substeps/s | cpu-norm M tet-substeps/s "
          "| elastic pass ms | elastic cpu-norm ms | CG it/substep | numpy ms/substep | numpy M tet-substeps/s "
          "| Taichi / numpy |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("floor"):
            continue
        rate = r["tets"] / r["taichi_s"] / 1e6
        if r["numpy_s"]:
            np_rate = r["tets"] / r["numpy_s"] / 1e6
            np_cols = f"{r['numpy_s'] * 1e3:.1f} | {np_rate:.3f} | {rate / np_rate:.1f}x"
        else:
            np_cols = "- | - | -"
        print(f"| {r['tets']:,} | {r['precision']} | {r['svd']} | {r['taichi_s'] * 1e3:.1f} | {rate:.3f} | "
              f"{r['tets'] / r['taichi_cpu_norm_s'] / 1e6:.3f} | {r['elastic_s'] * 1e3:.2f} | "
              f"{r['elastic_cpu_norm_s'] * 1e3:.2f} | {r['cg_iterations']} | {np_cols} |")
    print("\nFloor measured in this run:")
    for r in rows:
        if r.get("floor"):
            print(f"- {r['precision']} ({r['svd']} run): memory copy {r['copy_gbs']:.1f} GB/s "
                  f"(numpy, 256 MiB); ti.svd "
                  f"{r['ti_svd_per_s'] / 1e6:.2f} M/s; numpy svd {r['np_svd_per_s'] / 1e6:.2f} M/s")


if __name__ == "__main__":
    main()
