"""Output overhead per frame (the outputs issue's benchmark): writing the HDF5 cache, exporting USD and
rendering the 1280x720 preview, against the simulation's own time per frame.

Two shots: a demo cache written by ``make demo`` (its simulation seconds per frame are in the cache's
``frames/seconds``), and a synthetic 100-character cache made by repeating the demo's characters (its
simulation time per frame is measured in this run with ``bench/crowd_frame.py``'s 100-character shot,
one warm-up and one timed frame, unless ``--no-simulate``). Prints one table.

    python bench/output_overhead.py [--cache out/demo/shot.h5] [--characters 100] [--frames 12]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _characters(shot: dict, count: int) -> list[dict]:
    names = list(shot["characters"])
    out = []
    for i in range(count):
        c = shot["characters"][names[i % len(names)]]
        out.append({"name": f"c{i:03d}", "faces": c["faces"], "rest_points": c["rest_points"], "asset": c["asset"],
                    "cycle": c["cycle"], "mode": c["mode"], "points": c["points"],
                    "shift": np.array([2.0 * (i // 10), 0.0, 2.0 * (i % 10)])})
    return out


def _write_cache(path: Path, characters: list[dict], shot: dict, frames: int) -> float:
    """Write ``frames`` frames of these characters into a new shot cache; seconds per frame."""
    from crowd.shot_cache import ShotCacheWriter

    with ShotCacheWriter(path, characters=characters, fps=shot["fps"], frame_start=shot["frame_start"],
                         frame_end=shot["frame_start"] + frames - 1, scene_json=shot["scene"]) as cache:
        started = time.perf_counter()
        for index in range(frames):
            rows = []
            for c in characters:
                points = c["points"][min(index, len(c["points"]) - 1)] + c.get("shift", 0.0)
                rows.append((c["name"], points, points.mean(axis=0), 0.0))
            cache.write_frame(index, rows, {"substeps": 1, "contacts": 0, "kinetic_energy": 0.0,
                                            "elastic_energy": 0.0, "seconds": 0.0})
        return (time.perf_counter() - started) / frames


def _outputs(cache: Path, folder: Path, frames: int) -> dict:
    from crowd.render.preview import write_preview
    from crowd.usd_writer import write_usd

    started = time.perf_counter()
    write_usd(cache, folder / "shot.usdc", overwrite=True)
    usd = (time.perf_counter() - started) / frames
    s = write_preview(cache, folder / "preview.mp4", overwrite=True)
    count = len(s["frames"])
    return {"usd": usd, "render": s["render_seconds"] / count, "encode": s["encode_seconds"] / count}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default=str(ROOT / "out" / "demo" / "shot.h5"), help="a demo shot cache")
    parser.add_argument("--characters", type=int, default=100)
    parser.add_argument("--frames", type=int, default=12, help="frames written per measurement")
    parser.add_argument("--no-simulate", action="store_true", help="skip the 100-character simulation frame")
    args = parser.parse_args()
    from fem import backend

    backend.init(arch="cpu", precision="f32")
    from crowd.shot_cache import read_shot_cache

    shot = read_shot_cache(args.cache)
    sim_demo = float(np.mean(shot["frames"]["seconds"][1:])) if shot["frames"] else float("nan")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for label, count, sim in (("demo", len(shot["characters"]), sim_demo), (f"{args.characters} characters",
                                                                                args.characters, None)):
            characters = _characters(shot, count)
            frames = min(args.frames, shot["frames_done"])
            folder = tmp / label.replace(" ", "_")
            folder.mkdir()
            write = _write_cache(folder / "shot.h5", characters, shot, frames)
            out = _outputs(folder / "shot.h5", folder, frames)
            triangles = sum(len(c["faces"]) for c in characters)
            rows.append({"label": label, "count": count, "triangles": triangles, "sim": sim, "cache": write, **out})
    if not args.no_simulate:
        sys.path.insert(0, str(ROOT / "bench"))
        from crowd_frame import measure

        with tempfile.TemporaryDirectory() as assets:
            r = measure(args.characters, 1, "f32", assets)
        rows[1]["sim"] = r["total"] / r["frames"]
    print(f"output overhead per frame, 1280x720 preview, f32 (cache {args.cache}); shares are of the simulated "
          f"frame's time")
    print("| shot | characters | triangles | sim s/frame | cache s/frame (share) | USD s/frame (share) | "
          "preview render s/frame | encode s/frame |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        sim = r["sim"]
        share = (lambda x: f"{100 * x / sim:.2f} %") if sim and np.isfinite(sim) else (lambda x: "n/a")
        sim_text = f"{sim:.2f}" if sim and np.isfinite(sim) else "not measured"
        print(f"| {r['label']} | {r['count']} | {r['triangles']:,} | {sim_text} | {r['cache']:.4f} ({share(r['cache'])}) | "
              f"{r['usd']:.4f} ({share(r['usd'])}) | {r['render']:.3f} | {r['encode']:.3f} |")
    print(json.dumps(rows, default=float), file=sys.stderr)


if __name__ == "__main__":
    main()
