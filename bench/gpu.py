"""The CUDA check (issue 10, item 3): the same results on the GPU as on the CPU, then the benchmarks on CUDA.

One prepared script for a machine with a CUDA device (the device tool's GPU machine), sized to finish in
about ten minutes:

1. **Same results.** A scene of four bodies (corotated, hardening corotated, stable neo-Hookean and
   extrapolated neo-Hookean; diagonal and Green damping), thrown onto a plane collider with friction, stepped
   ``--steps`` implicit substeps, each configuration in its own process (Taichi's precision is per process):
   CPU with the SIMD-lane SVD (the CPU default), CPU with ``ti.svd`` (the SVD CUDA runs), and CUDA, in f32 and
   f64. Each run is compared with the CPU ``ti.svd`` run of its precision: the largest position difference
   over the largest displacement of the run (how far anything moved), against ``TOLERANCE``: f32 1e-4 and f64
   1e-9, 40x and 55x what the CPU's two SVDs differ by (2.4e-6 and 1.8e-11, measured on the build machine:
   round-off alone, through 40 substeps of contact and CG). A kernel that computed something else on CUDA
   would differ by a share of the motion itself.
2. **The gpu-marked tests** (``pytest -m gpu``: the demo shot on CUDA against the CPU, f64).
3. **The benchmarks on CUDA**: ``bench/fem_step.py`` (implicit step, f32, ``ti.svd``) and
   ``bench/crowd_frame.py`` (1, 10 and 100 characters), their tables printed as they come.

Exit status 0 when every check passed, 1 when one failed, 2 when no CUDA device is present. ``--cpu-only``
runs part 1 without CUDA (the comparison itself, on any machine; the suite does so).

    python bench/gpu.py [--steps 40] [--cpu-only] [--skip-tests] [--skip-bench]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: Largest position difference over the largest displacement of the run, per precision.
TOLERANCE = {"f32": 1e-4, "f64": 1e-9}

#: (arch, svd) of each run; the reference of a precision is ("cpu", "scalar").
RUNS = (("cpu", "scalar"), ("cpu", "lanes"), ("cuda", "scalar"))


def cuda_present() -> bool:
    """Whether Taichi was built with CUDA and a device node exists."""
    try:
        import taichi as ti

        return bool(ti._lib.core.with_cuda()) and bool(glob.glob("/dev/nvidia[0-9]*"))
    except (ImportError, AttributeError):
        return False


def _scene_worker(arch: str, precision: str, svd: str, steps: int, out: str) -> None:
    """Step the check scene and save x0, x, v (float64) into ``out`` (.npz)."""
    sys.path.insert(0, str(ROOT))
    from fem import backend

    backend.init(arch=arch, precision=precision, svd=svd)
    from collision import ColliderPlane
    from fem.generators import bcc_tet_mesh, box_tet_mesh
    from fem.materials import Corotated, HardeningCorotated, NeoHookeanExtrapolated, StableNeoHookean
    from fem.model import ModelBuilder
    from fem.solver import Solver

    materials = [Corotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0),
                 HardeningCorotated(youngs_modulus=1e5, poisson_ratio=0.3, density=1100.0,
                                    hardening_strain=0.05, hardening_factor=5.0),
                 StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.45, density=900.0),
                 NeoHookeanExtrapolated(youngs_modulus=1e5, poisson_ratio=0.3, density=1000.0, j_threshold=0.6)]
    meshes = [box_tet_mesh((6, 4, 4), (0.3, 0.2, 0.2), origin=(0.0, 0.002, 0.0)),
              bcc_tet_mesh((4, 4, 4), 0.05),
              box_tet_mesh((4, 4, 6), (0.2, 0.2, 0.3), origin=(0.5, 0.001, 0.0)),
              box_tet_mesh((4, 2, 4), (0.2, 0.1, 0.2), origin=(-0.5, 0.003, 0.0))]
    builder = ModelBuilder()
    for i, (mesh, material) in enumerate(zip(meshes, materials)):
        builder.add_body(mesh, material, name=f"b{i}", damping=0.01 * (i + 1),
                         damping_model="diagonal" if i % 2 == 0 else "green")
    model = builder.finalize()
    solver = Solver(model)
    state, control = model.state(), model.control()
    rng = np.random.default_rng(3)
    n = model.vertex_count
    x0 = model.host_rest_positions + 0.004 * rng.standard_normal((n, 3))
    state.set(positions=x0, velocities=0.3 * rng.standard_normal((n, 3)) + [0.4, -1.5, 0.0])
    floor = ColliderPlane(friction=0.6)
    contacts = 0
    for _ in range(steps):
        solver.step(state, state, control, 5e-4, colliders=[floor])
        contacts += solver.contact_count
    np.savez(out, x0=backend.to_real(x0).astype(np.float64), x=state.positions(), v=state.velocities(),
             contacts=contacts, tets=model.tet_count)


def compare(reference: dict, run: dict) -> dict:
    """The largest position difference [m] between two runs, the reference's largest displacement [m], and
    their ratio (what TOLERANCE bounds)."""
    diff = float(np.abs(np.asarray(run["x"]) - np.asarray(reference["x"])).max())
    motion = float(np.abs(np.asarray(reference["x"]) - np.asarray(reference["x0"])).max())
    return {"diff": diff, "motion": motion, "ratio": diff / motion if motion > 0 else float("inf")}


def same_results(steps: int, archs: tuple[str, ...]) -> tuple[list[dict], bool]:
    """Part 1: the table rows and whether every run is within TOLERANCE of its precision's reference."""
    rows, ok = [], True
    with tempfile.TemporaryDirectory(prefix="gpu-check-") as folder:
        for precision in ("f32", "f64"):
            results = {}
            for arch, svd in (r for r in RUNS if r[0] in archs):
                out = os.path.join(folder, f"{arch}-{precision}-{svd}.npz")
                started = time.perf_counter()
                done = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", arch, precision,
                                       svd, str(steps), out], cwd=ROOT, capture_output=True, text=True)
                if done.returncode:
                    tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
                    rows.append({"run": f"{arch} {precision} {svd}", "error": tail[:300]})
                    ok = False
                    continue
                results[(arch, svd)] = dict(np.load(out))
                results[(arch, svd)]["seconds"] = time.perf_counter() - started
            reference = results.get(("cpu", "scalar"))
            for (arch, svd), run in results.items():
                row = {"run": f"{arch} {precision} {svd}", "tets": int(run["tets"]),
                       "contacts": int(run["contacts"]), "seconds": run["seconds"]}
                if reference is not None and (arch, svd) != ("cpu", "scalar"):
                    row.update(compare(reference, run))
                    row["pass"] = row["ratio"] <= TOLERANCE[precision]
                    ok = ok and row["pass"]
                rows.append(row)
    return rows, ok


def _print_results(rows: list[dict], steps: int) -> None:
    print(f"Same results: the four-body scene, {steps} substeps; each run against the CPU ti.svd run of its "
          "precision (largest position difference over the largest displacement)")
    print("| run | tets | contacts | s | max |dx| m | max displacement m | ratio | tolerance | pass |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['run']} | - | - | - | - | - | - | - | failed: {r['error']} |")
        elif "ratio" in r:
            precision = r["run"].split()[1]
            print(f"| {r['run']} | {r['tets']:,} | {r['contacts']} | {r['seconds']:.0f} | {r['diff']:.3g} | "
                  f"{r['motion']:.3g} | {r['ratio']:.3g} | {TOLERANCE[precision]:g} | "
                  f"{'yes' if r['pass'] else 'NO'} |")
        else:
            print(f"| {r['run']} (reference) | {r['tets']:,} | {r['contacts']} | {r['seconds']:.0f} | - | - | - | - "
                  "| - |")
    sys.stdout.flush()


def _run(cmd: list[str]) -> int:
    print(f"\n$ {' '.join(cmd)}", flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=40, help="substeps of the check scene")
    parser.add_argument("--cpu-only", action="store_true", help="part 1 on the CPU alone (no CUDA needed)")
    parser.add_argument("--skip-tests", action="store_true", help="leave out pytest -m gpu")
    parser.add_argument("--skip-bench", action="store_true", help="leave out the benchmarks on CUDA")
    parser.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        arch, precision, svd, steps, out = args.worker
        _scene_worker(arch, precision, svd, int(steps), out)
        return 0
    if not args.cpu_only and not cuda_present():
        print("bench/gpu.py: no CUDA device here (Taichi without CUDA, or no /dev/nvidia*); --cpu-only runs the "
              "comparison on the CPU", file=sys.stderr)
        return 2
    if not args.cpu_only:
        done = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv"],
                              capture_output=True, text=True)
        print(done.stdout.strip() or "nvidia-smi: no output", flush=True)
    rows, ok = same_results(args.steps, ("cpu",) if args.cpu_only else ("cpu", "cuda"))
    _print_results(rows, args.steps)
    print(json.dumps({"same_results": rows, "pass": ok}, default=float))
    if args.cpu_only:
        return 0 if ok else 1
    if not args.skip_tests:
        ok = _run([sys.executable, "-m", "pytest", "-q", "-m", "gpu", "tests", "-p", "no:cacheprovider"]) == 0 and ok
    if not args.skip_bench:
        ok = _run([sys.executable, "bench/fem_step.py", "--arch", "cuda", "--sizes", "100k,1M",
                   "--precisions", "f32", "--svd", "scalar", "--numpy-max-tets", "0"]) == 0 and ok
        ok = _run([sys.executable, "bench/crowd_frame.py", "--arch", "cuda", "--sizes", "1", "10", "100",
                   "--frames", "2"]) == 0 and ok
    print(f"\nbench/gpu.py: {'every check passed' if ok else 'a check FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
