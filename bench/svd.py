"""3x3 SVD throughput: the SIMD-lane SVD (fem.svd_kernels) against ``ti.svd``, same process, same inputs.

Prints one table: million SVDs per second in float32 and float64 (each precision in its own process, since
Taichi's precision is per process), median over repetitions, both as wall-clock rate and as "cpu-norm" (work
over this process's CPU seconds per thread: the rate on dedicated cores, which holds up when other jobs share
the machine), plus the worst sigma error against numpy float64.

Inputs: ``--count`` matrices, one eighth each of uniform [-1, 1] entries, deformation gradients I + 0.3 N(0, 1),
near-singular (rank 2 plus 1e-6 noise), rank 2, reflections Q diag(1, 1, -b), rotations, diagonals and
inverted I + 0.3 N with a column negated. Both variants read the (21, count) lane scratch and write U, V,
sigma into it.

    python bench/svd.py [--count 1048576] [--precisions f32,f64] [--threads N] [--reps 5]
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def _inputs(count, rng):
    """Test matrices, shape (count, 3, 3), in eight families."""
    k = count // 8
    groups = [rng.uniform(-1.0, 1.0, (k, 3, 3)), np.eye(3) + 0.3 * rng.standard_normal((k, 3, 3))]
    a = rng.standard_normal((k, 3, 2)) @ rng.standard_normal((k, 2, 3))
    groups += [a + 1e-6 * rng.standard_normal((k, 3, 3)), a]
    q, _ = np.linalg.qr(rng.standard_normal((k, 3, 3)))
    groups += [q * np.stack([np.ones(k), np.ones(k), -rng.uniform(0.5, 1.0, k)], 1)[:, None, :],
               q * np.sign(np.linalg.det(q))[:, None, None]]
    groups += [np.einsum("ni,ij->nij", rng.uniform(-2.0, 2.0, (k, 3)), np.eye(3))]
    inv = np.eye(3) + 0.3 * rng.standard_normal((count - 7 * k, 3, 3))
    inv[:, :, 0] *= -1.0
    return np.concatenate(groups + [inv])


def _worker(precision, count, threads, reps):
    from fem import backend

    backend.init(arch="cpu", precision=precision, threads=threads)
    import taichi as ti

    from fem import svd_kernels as sv
    from fem.svd import signed_svd

    @ti.kernel
    def svd_scalar(svd: ti.types.ndarray(ndim=2)):
        for i in range(svd.shape[1]):
            A = ti.Matrix([[svd[3 * r + c, i] for c in ti.static(range(3))] for r in ti.static(range(3))])
            U, S, V = ti.svd(A, backend.real)
            for r, c in ti.static(ti.ndrange(3, 3)):
                svd[sv.ROW_U + 3 * r + c, i] = U[r, c]
                svd[sv.ROW_V + 3 * r + c, i] = V[r, c]
            for r in ti.static(range(3)):
                svd[sv.ROW_SIGMA + r, i] = S[r, r]

    A = _inputs(count, np.random.default_rng(0))
    count = len(A)
    svd = sv.scratch(count)
    host = svd.to_numpy()
    host[:9, :count] = A.reshape(count, 9).T
    variants = {"lanes": lambda: sv.signed_svd_scratch(svd), "ti.svd": lambda: svd_scalar(svd)}
    _, sigma_ref, _ = signed_svd(A)
    norm = np.linalg.norm(A, axis=(1, 2))
    rows = []
    for name, run in variants.items():
        start = time.perf_counter()
        svd.from_numpy(host)
        run()
        ti.sync()
        first_s = time.perf_counter() - start
        walls, cpus = [], []
        for _ in range(reps):
            svd.from_numpy(host)
            ti.sync()
            c0, t0 = time.process_time(), time.perf_counter()
            run()
            ti.sync()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        out = svd.to_numpy().astype(np.float64)
        sigma = out[sv.ROW_SIGMA:sv.ROW_SIGMA + 3, :count].T
        error = float((np.abs(sigma - sigma_ref).max(axis=1) / np.maximum(norm, 1e-300)).max())
        wall, cpu = float(np.median(walls)), float(np.median(cpus))
        used = threads or os.cpu_count() or 1
        rows.append({"precision": precision, "variant": name, "count": count, "first_s": first_s,
                     "wall_s": wall, "rate": count / wall, "cpu_norm_rate": count / max(cpu / used, 1e-12),
                     "sigma_error": error, "nan": int(np.isnan(out).sum())})
        print(f"  {precision} {name}: {count / wall / 1e6:.2f} M/s", file=sys.stderr, flush=True)
    print(json.dumps(rows))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=1 << 20)
    parser.add_argument("--precisions", default="f32,f64")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        _worker(args.worker, args.count, args.threads, args.reps)
        return
    rows = []
    for precision in args.precisions.split(","):
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", precision, "--count", str(args.count),
               "--reps", str(args.reps)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
        rows.extend(json.loads(out.strip().splitlines()[-1]))
    threads = args.threads or os.cpu_count()
    print(f"\n3x3 SVD, {threads} threads, {args.count:,} matrices, median of {args.reps}, "
          f"{time.strftime('%Y-%m-%d')}")
    print("| prec | variant | M SVD/s (wall) | M SVD/s (cpu-norm) | x ti.svd (wall) | first call s "
          "| max sigma error / |F| | NaN |")
    print("|---|---|---|---|---|---|---|---|")
    base = {r["precision"]: r["rate"] for r in rows if r["variant"] == "ti.svd"}
    for r in rows:
        print(f"| {r['precision']} | {r['variant']} | {r['rate'] / 1e6:.2f} | {r['cpu_norm_rate'] / 1e6:.2f} | "
              f"{r['rate'] / base[r['precision']]:.2f}x | {r['first_s']:.2f} | {r['sigma_error']:.1e} | "
              f"{r['nan']} |")


if __name__ == "__main__":
    main()
