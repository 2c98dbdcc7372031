"""Weak and strong scaling of one crowd shot across MPI ranks, one thread per rank (issue 9's benchmark).

Built-in characters (three variants, 0.09 m tets, about 2,000 tets each) stand in a grid 0.78 m apart,
every other column thrown into its neighbour at 1.5 m/s so that contacts happen, across ranks too, on a
ground plane.
Each row is a separate ``crowd run`` (``mpiexec -n R`` for R > 1) of ``--frames`` simulated frames; s/frame is
the median of the frames' wall seconds as rank 0 wrote them into the cache (``frames/seconds``: waiting for
the other ranks included), leaving out the first simulated frame, which compiles the kernels of a new arena
size; the exchange columns come from the run's summary (the whole run, first frame included):

- *exchanged*: what every rank sent per substep, all collectives counted (the bounding boxes, the tet states
  of characters in islands spanning ranks, the substep agreement, and per frame the surfaces gathered on
  rank 0), in bytes, averaged over substeps;
- *exchange*: seconds per substep spent in the contact exchange (boxes, pairs, state gather), the slowest
  rank's, waiting for the other ranks included.

Weak scaling keeps ``--per-rank`` characters per rank; strong scaling runs ``--strong`` characters on every
rank count. Efficiency is t(1) / t(R) for strong and t(1 rank) / t(R ranks) per frame for weak scaling.

    python bench/mpi_scaling.py [--ranks 1 2] [--per-rank 4] [--strong 8] [--frames 6]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def scene_text(count: int, frames: int, cache: str) -> str:
    columns = max(2, math.ceil(math.sqrt(count)))
    lines = [f'[shot]\nname = "mpi{count}"\nframe_end = {frames + 1}\n',
             f'[solver]\nprecision = "f32"\nthreads = 1\ncache = "{cache}"\n',
             '[defaults]\nasset = "builtin:round"\nedge_length = 0.09\norientation = "yaw"\n']
    assets = ["builtin:round", "builtin:tall", "builtin:stout"]
    for i in range(count):
        row, column = divmod(i, columns)
        velocity = 1.5 if column % 2 == 0 else 0.0
        lines.append(f'[[character]]\nname = "c{i:03d}"\nasset = "{assets[i % 3]}"\ncycle = "idle"\n'
                     f'offset = {0.1 * i:.2f}\nposition = [{0.78 * column:.3f}, 0.0, {0.85 * row:.3f}]\n'
                     f'velocity = [{velocity}, 0.0, 0.0]\n')
    lines.append('[[collider]]\nkind = "plane"\nfriction = 0.5\n')
    lines.append('[output]\ncheckpoint_every = 0\n')
    return "\n".join(lines)


def run(count: int, ranks: int, frames: int, folder: Path, cache: str) -> dict:
    scene = folder / f"scene{count}.toml"
    scene.write_text(scene_text(count, frames, cache))
    out = folder / f"out{count}_{ranks}"
    command = [sys.executable, "-m", "crowd", "--quiet", "run", str(scene), "-o", str(out), "--overwrite"]
    if ranks > 1:
        command = [str(Path(sys.executable).with_name("mpiexec")), "-n", str(ranks), *command]
    subprocess.run(command, cwd=ROOT, check=True, capture_output=True, text=True)
    summary = json.loads((out / "summary.json").read_text())
    from crowd.shot_cache import read_shot_cache

    seconds = read_shot_cache(out / "shot.h5")["frames"]["seconds"]
    mpi = summary.get("mpi", {})
    substeps = summary["substeps"]
    # index 0 is the start, 1 the first (compiling) step; a one-frame warm-up run has no timed frame
    per_frame = float(np.median(seconds[2:])) if len(seconds) > 2 else float("nan")
    return {"count": count, "ranks": ranks, "tets": summary["tets"], "substeps": substeps, "per_frame": per_frame,
            "contacts": summary["contacts"],
            "bytes": sum(mpi.get("bytes_sent_per_rank", [0])) / max(substeps, 1),
            "exchange": max(mpi.get("exchange_seconds_per_rank", [0.0])) / max(substeps, 1),
            "cross": mpi.get("cross_rank_substeps", 0)}


def table(title: str, rows: list, base: float, weak: bool) -> None:
    print(f"\n{title}")
    print("| ranks | characters | tets | substeps | s/frame | efficiency | contacts | exchanged B/substep | "
          "exchange ms/substep | substeps with cross-rank contact |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        efficiency = base / r["per_frame"] if weak else base / (r["per_frame"] * r["ranks"])
        print(f"| {r['ranks']} | {r['count']} | {r['tets']:,} | {r['substeps']} | {r['per_frame']:.2f} | "
              f"{efficiency:.2f} | {r['contacts']:,} | {r['bytes']:,.0f} | {1e3 * r['exchange']:.2f} | "
              f"{r['cross']} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--per-rank", type=int, default=4)
    parser.add_argument("--strong", type=int, default=8)
    parser.add_argument("--frames", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder, cache = Path(scratch), str(Path(scratch) / "cache")
        run(2, 1, 1, folder, cache)  # warm the asset caches (meshes, cycles) and the kernel cache
        weak = [run(args.per_rank * r, r, args.frames, folder, cache) for r in args.ranks]
        strong = [run(args.strong, r, args.frames, folder, cache) for r in args.ranks]
    print(f"MPI scaling, f32, one thread per rank, median of {args.frames - 1} frames (the first step left out)")
    table(f"weak scaling: {args.per_rank} characters per rank", weak, weak[0]["per_frame"], weak=True)
    table(f"strong scaling: {args.strong} characters", strong, strong[0]["per_frame"], weak=False)


if __name__ == "__main__":
    main()
