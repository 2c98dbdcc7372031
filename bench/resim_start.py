"""Seconds from ``crowd run --from-frame N`` to the first substep, on the demo shot, after a parameter edit.

The animator's loop (docs/workflow.md): change one character's stiffness and re-sim from a checkpoint. What
must not be redone: meshing the assets and extending their cycles (content-hashed disk caches) and compiling
kernels (Taichi's offline cache). The benchmark:

1. simulates the demo scene (examples/tilt_crowd.toml) for ``--frames`` frames with a checkpoint every 10
   into a scratch folder (skipped with ``--reuse`` when that cache exists);
2. edits the scene with an ``[[override]]`` (one character's Young's modulus) and runs
   ``crowd run EDITED -o OUT --from-frame 11`` in fresh processes, each measured from the process start to
   the first call of ``Solver.step``: with every cache warm, and with the mesh and cycle caches emptied
   (everything made again: the cold first run of a shot on a new machine).

It prints one table (median of ``--repeat`` warm runs), and where the time went in the warm run.

    python bench/resim_start.py [--frames 12] [--repeat 3] [--reuse] [--scratch out/bench_resim]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "tilt_crowd.toml"

# Runs in the child: time every phase up to the first substep, print one JSON line, then stop the run.
CHILD = r"""
import json, os, sys, time
started = time.perf_counter()
marks = {}
import fem.solver, crowd.shot, crowd.assets
marks["imports"] = time.perf_counter() - started
build = crowd.shot.Shot.__init__
def timed_build(self, *a, **k):
    t = time.perf_counter(); build(self, *a, **k); marks["build"] = time.perf_counter() - t
crowd.shot.Shot.__init__ = timed_build
class FirstSubstep(BaseException):  # not an Exception: main() must not catch it
    pass
def first_step(self, *a, **k):
    marks["first_substep"] = time.perf_counter() - started
    raise FirstSubstep
fem.solver.Solver.step = first_step
from crowd.cli import main
try:
    main(sys.argv[1:])
except FirstSubstep:
    pass
print("RESIM_START " + json.dumps(marks), flush=True)
"""


def scene_data(frames: int, cache: Path) -> dict:
    data = tomllib.loads(SCENE.read_text())
    data["shot"]["frame_end"] = data["shot"]["frame_start"] + frames - 1
    data["solver"]["cache"] = str(cache)
    data["output"]["checkpoint_every"] = 10
    return data


def write_toml(path: Path, data: dict) -> None:
    """A small TOML writer for the scene's value types (tables, arrays of tables, numbers, strings)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        return repr(v)

    lines = []
    for key, table in data.items():
        for entry in table if isinstance(table, list) else [table]:
            lines.append(f"[[{key}]]" if isinstance(table, list) else f"[{key}]")
            lines += [f"{k} = {value(v)}" for k, v in entry.items()]
            lines.append("")
    path.write_text("\n".join(lines))


def child_run(scene: Path, out: Path) -> dict:
    """One ``crowd run --from-frame 11`` in a fresh interpreter; the phase times [s] it printed."""
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", CHILD, "run", str(scene), "-o", str(out), "--from-frame", "11"],
                            capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - started
    line = [x for x in result.stdout.splitlines() if x.startswith("RESIM_START ")]
    if not line or "first_substep" not in line[0]:
        raise RuntimeError(f"the re-sim did not reach a substep:\n{result.stdout}\n{result.stderr}")
    marks = json.loads(line[0].split(" ", 1)[1])
    marks["process"] = wall  # includes the interpreter's own start
    return marks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--reuse", action="store_true", help="reuse the scratch reference cache when present")
    parser.add_argument("--scratch", default="out/bench_resim")
    args = parser.parse_args()
    scratch = (ROOT / args.scratch).resolve()
    cache = scratch / "crowd-cache"
    reference = scratch / "reference"
    data = scene_data(args.frames, cache)
    base = scratch / "tilt_crowd.toml"
    if not (args.reuse and (reference / "shot.h5").is_file()):
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir(parents=True)
        write_toml(base, data)
        print(f"simulating the reference ({args.frames} frames) ...", flush=True)
        subprocess.run([sys.executable, "-m", "crowd", "--quiet", "run", str(base), "-o", str(reference)],
                       check=True, cwd=ROOT)
    edited = scratch / "edited.toml"
    data["override"] = [{"characters": ["crowd_03"], "youngs_modulus": 3.0e5}]
    write_toml(edited, data)

    def fresh_copy(name):
        out = scratch / name
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        shutil.copy2(reference / "shot.h5", out / "shot.h5")
        return out

    warm = [child_run(edited, fresh_copy(f"warm{i}")) for i in range(args.repeat)]
    moved = scratch / "crowd-cache-warm"
    shutil.rmtree(moved, ignore_errors=True)
    cache.rename(moved)
    try:
        cold = child_run(edited, fresh_copy("cold"))
    finally:
        shutil.rmtree(cache, ignore_errors=True)
        moved.rename(cache)
    keys = ("imports", "build", "first_substep", "process")
    print()
    print("| run | imports [s] | shot build [s] | first substep [s] |")
    print("|---|---|---|---|")
    median = {k: statistics.median(m[k] for m in warm) for k in keys}
    print(f"| warm caches, median of {len(warm)} | {median['imports']:.2f} | {median['build']:.2f} | "
          f"{median['first_substep']:.2f} |")
    print(f"| mesh and cycle caches empty | {cold['imports']:.2f} | {cold['build']:.2f} | {cold['first_substep']:.2f} |")
    print()
    print("first substep: seconds from the interpreter's first line to the first Solver.step call (the cache "
          "read, checkpoint restore and kernel compiles between build and substep included).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
