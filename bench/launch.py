"""Kernel launch overhead: Taichi's own call against the direct launch of :mod:`fem.launch`.

A small arena (a box of about 2,000 tets, a lone character's size) is stepped, and a few of its kernels are
called back to back, each way in alternated rounds within one run: microseconds per call (the fastest round,
the kernel's own work included), and whole substeps (``Solver.step`` with a plane collider) in milliseconds.
The substep row is what a lone character pays per substep beyond its work; a crowd's arena spreads it over
many more tets.

    python bench/launch.py [--calls 2000] [--rounds 5] [--steps 200] [--precision f32]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _best(fn, count: int, rounds: int) -> tuple[float, float]:
    """(direct, Taichi's call): the fastest of ``rounds`` alternated rounds of ``count`` calls, s per call."""
    from fem import launch

    best = [float("inf"), float("inf")]
    for _ in range(rounds):
        for way in (0, 1):
            with launch.taichi_calls_only() if way else contextlib.nullcontext():
                fn()  # the first call of a way may compile or cache
                started = time.perf_counter()
                for _ in range(count):
                    fn()
                best[way] = min(best[way], (time.perf_counter() - started) / count)
    return best[0], best[1]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=2000, help="calls per round for the kernel rows")
    parser.add_argument("--rounds", type=int, default=5, help="alternated rounds per row")
    parser.add_argument("--steps", type=int, default=200, help="substeps per round for the substep row")
    parser.add_argument("--precision", choices=("f32", "f64"), default="f32")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import taichi as ti

    from fem import backend

    backend.init(arch="cpu", precision=args.precision)
    from collision import ColliderPlane
    from fem import launch
    from fem import solver_kernels as sk
    from fem.generators import box_tet_mesh
    from fem.materials import StableNeoHookean
    from fem.model import ModelBuilder
    from fem.solver import Solver

    builder = ModelBuilder()
    builder.add_body(box_tet_mesh((7, 7, 7), (0.35, 0.35, 0.35), origin=(0.0, 0.01, 0.0)),
                     StableNeoHookean(youngs_modulus=1e5, poisson_ratio=0.4, density=1000.0), name="box",
                     damping=0.02)
    model = builder.finalize()
    solver = Solver(model)
    state, control = model.state(), model.control()
    plane = ColliderPlane()
    dt = 1e-3
    solver.step(state, state, control, dt, colliders=(plane,))
    m = solver.step_loops.serial_model if solver.step_loops.next_serial() else model
    rows = [
        ("advance_positions (4 templates, 1 float)",
         lambda: sk.advance_positions(m, state.x, solver._w, dt, solver._x_new)),
        ("half_step_rhs (5 templates, 4 floats)",
         lambda: sk.half_step_rhs(m, control, state.v, solver._force, 0.0, -9.81, 0.0, 0.5 * dt, solver._cg)),
        ("count_non_finite (5 templates, an i32 result)",
         lambda: sk.count_non_finite(model, state.x, state.v, solver._vertex_term, solver._chunk_flag)),
    ]
    print(f"# kernel launches, {model.tet_count} tets, {args.precision}, fastest of {args.rounds} alternated "
          f"rounds")
    print("| call | Taichi's call | direct | ratio |")
    print("|---|---|---|---|")
    for name, fn in rows:
        direct, taichi = _best(fn, args.calls, args.rounds)
        print(f"| {name} | {taichi * 1e6:.1f} us | {direct * 1e6:.1f} us | {taichi / direct:.2f}x |")

    def steps():
        for _ in range(args.steps):
            solver.step(state, state, control, dt, colliders=(plane,))

    direct, taichi = _best(steps, 1, args.rounds)
    before = sum(launch.call_counts())
    solver.step(state, state, control, dt, colliders=(plane,))
    launches = sum(launch.call_counts()) - before
    print(f"| Solver.step, {launches} launches | {taichi / args.steps * 1e3:.3f} ms | "
          f"{direct / args.steps * 1e3:.3f} ms | {taichi / direct:.2f}x |")
    ti.sync()
    return 0


if __name__ == "__main__":
    sys.exit(main())
