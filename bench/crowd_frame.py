"""Crowd frame cost by stage for 1, 10 and 100 built-in characters (issue 7's benchmark).

Each size is a scatter of built-in characters (three variants) standing on the ground in crowd mode, with
contact between characters. The shot is built (meshing and cycle extension cached in a temporary folder,
timed as "build"), one frame is run to warm up, then ``--frames`` frames are timed, stage by stage:
cycle sampling and the rigid layer, the rest state, the FEM step (elasticity, damping CG, colliders),
contact between characters, the target springs and uploads, and the output (surfaces and deviations).
Prints one table; the cost per character-tet and substep should stay flat as the crowd grows. Since the
damping CG's iterations per substep differ between characters (and so between crowds of different draws),
the table also gives the CG iterations per substep (position and velocity solves, each the max over the
arena's bodies, as ``Solver.last_cg_iterations``) and the FEM step's cost per tet and CG iteration, the
cost the arena's size alone changes.

Cost growth (issue 10): ``--sizes`` grows the characters per shot; ``--edge-lengths`` grows the tets per
character (the tet edge of every asset's meshing [m]: 0.09 gives about 2,000 tets per character, 0.042 about
ten times as many), each row a separate process; both report the cost per character-tet and substep.

    python bench/crowd_frame.py [--sizes 1 10 100] [--edge-lengths 0.09 0.042] [--frames 2] [--precision f32]
                                [--threads N] [--keep-cores-awake] [--arch cpu|cuda]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _scene(count: int, cache: str, precision: str, edge_length: float = 0.09):
    from crowd.scene import parse_scene

    side = 1.1 * math.ceil(math.sqrt(2 * count))
    layout = {"kind": "scatter", "name": "c", "count": count, "seed": 1, "min_spacing": 1.0,
              "region": [-side / 2, -side / 2, side / 2, side / 2],
              "assets": ["builtin:round", "builtin:tall", "builtin:stout"], "offset_range": [0.0, 2.0]}
    return parse_scene({"shot": {"name": f"bench{count}", "frame_end": 100}, "solver": {"precision": precision,
                        "cache": cache}, "defaults": {"edge_length": edge_length}, "layout": [layout],
                        "collider": [{"kind": "plane"}]}, path="bench.toml")


def _timed(owner, name: str, totals: dict, key: str) -> None:
    method = getattr(owner, name)

    def wrapper(*args, **kwargs):
        started = time.perf_counter()
        try:
            return method(*args, **kwargs)
        finally:
            totals[key] = totals.get(key, 0.0) + time.perf_counter() - started

    setattr(owner, name, wrapper)


def measure(count: int, frames: int, precision: str, cache: str, edge_length: float = 0.09,
            threads: int | None = None, arch: str = "cpu") -> dict:
    from fem import backend

    backend.init(arch=arch, precision=precision, threads=threads)
    from crowd.shot import Shot

    started = time.perf_counter()
    shot = Shot(_scene(count, cache, precision, edge_length))
    build = time.perf_counter() - started
    shot.run(frame_end=2)  # compile and warm up
    totals: dict = {}
    _timed(shot, "_place", totals, "rigid layer")
    _timed(shot, "_set_rest_state", totals, "rest state")
    _timed(shot.solver, "step", totals, "FEM step")
    _timed(shot.solver, "apply_targets", totals, "springs")
    _timed(shot, "_emit", totals, "output")
    if shot.contact is not None:
        _timed(shot.contact, "resolve", totals, "contact")
    iterations = [0]
    step = shot.solver.step

    def counted(*args, **kwargs):
        step(*args, **kwargs)
        iterations[0] += sum(shot.solver.last_cg_iterations)

    shot.solver.step = counted
    started = time.perf_counter()
    summary = shot.run(frame_end=1 + frames)
    total = time.perf_counter() - started
    return {"count": count, "edge": edge_length, "tets": shot.model.tet_count, "build": build, "frames": frames,
            "substeps": summary["substeps"], "total": total, "cg iterations": iterations[0], **totals}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 100])
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--precision", choices=["f32", "f64"], default="f32")
    parser.add_argument("--edge-lengths", type=float, nargs="+", default=[0.09],
                        help="tet edge lengths [m] to run every size at (tets per character grow as edge^-3)")
    parser.add_argument("--edge", type=float, default=0.09, help=argparse.SUPPRESS)
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # a subprocess per size
    parser.add_argument("--cache", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--arch", choices=["cpu", "cuda"], default="cpu", help="Taichi backend")
    parser.add_argument("--threads", type=int, default=None,
                        help="Taichi CPU threads (default: all cores); 1 shows the cost without the worker hand-offs")
    parser.add_argument("--keep-cores-awake", action="store_true",
                        help="run with crowd.awake.keep_cores_awake (idle-priority spinners), as crowd --keep-cores-awake")
    args = parser.parse_args()
    if args.one is not None:
        print(repr(measure(args.one, args.frames, args.precision, args.cache, args.edge, args.threads, args.arch)))
        return
    stages = ["rigid layer", "rest state", "FEM step", "contact", "springs", "output"]
    header = (f"| characters | edge m | tets/character | tets | build s | substeps/frame | s/frame | " + " | ".join(stages)
              + " | µs per tet-substep | CG iterations/substep | FEM ns per tet and CG iteration |")
    print(f"crowd frame by stage, {args.arch}, {args.precision}, {args.threads or 'all'} threads, {args.frames} timed frames after "
          f"one warm-up frame; stage columns are % of the frame")
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    awake = contextlib.nullcontext()
    if args.keep_cores_awake:
        sys.path.insert(0, str(ROOT))
        from crowd.awake import keep_cores_awake

        awake = keep_cores_awake()
    with tempfile.TemporaryDirectory() as cache, awake:
        for edge, count in ((e, c) for e in args.edge_lengths for c in args.sizes):
            out = subprocess.run([sys.executable, __file__, "--one", str(count), "--frames", str(args.frames),
                                  "--precision", args.precision, "--cache", cache, "--edge", str(edge),
                                  "--arch", args.arch]
                                 + (["--threads", str(args.threads)] if args.threads else []), cwd=ROOT,
                                 capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
            r = eval(out)  # noqa: S307 - our own subprocess prints a dict literal
            per_frame = r["total"] / r["frames"]
            substeps = r["substeps"] / r["frames"]
            shares = " | ".join(f"{100 * r.get(s, 0.0) / r['total']:.0f}" for s in stages)
            print(f"| {r['count']} | {r['edge']:g} | {r['tets'] // r['count']:,} | {r['tets']:,} | {r['build']:.1f} | {substeps:.0f} | {per_frame:.2f} | {shares} | "
                  f"{1e6 * r['total'] / (r['substeps'] * r['tets']):.2f} | {r['cg iterations'] / r['substeps']:.1f} | "
                  f"{1e9 * r['FEM step'] / (max(r['cg iterations'], 1) * r['tets']):.1f} |")


if __name__ == "__main__":
    main()
