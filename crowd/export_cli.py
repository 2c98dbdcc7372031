"""``crowd export`` (a shot cache to USD or a mesh sequence) and ``crowd inspect`` (what a cache holds).

A plug-in of :mod:`crowd.cli`: ``add_parsers(sub)`` adds the subcommands, ``COMMANDS`` maps them to handlers.
Nothing heavy is imported at module level (h5py, meshio and usd-core load when a command runs).
"""

from __future__ import annotations

import argparse
import json
import sys

FORMATS = ("usd", "ply", "obj", "vtu")
#: Root attributes inspect reports in its own fields; any others are listed under "attributes".
KNOWN_ATTRIBUTES = {"format", "format_version", "fps", "frame_start", "frame_end", "frame_count", "frames_done",
                    "complete", "units", "up_axis", "scene", "character_names"}
#: Members of an extra group listed by name in the text report; more are summarised.
LISTED_MEMBERS = 8


def add_parsers(sub) -> None:
    export = sub.add_parser("export", help="export a shot cache (shot.h5) to USD or a per-frame mesh sequence",
                            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                            description="Write a shot cache's characters (and colliders) as one USD file, or "
                                        "as <character>.####.ply|obj|vtu files in a folder (docs/outputs.md).")
    export.add_argument("cache", help="shot cache (shot.h5, or the crowd run output folder holding it)")
    export.add_argument("-o", "--output", required=True,
                        help="USD file (.usdc, .usd, .usda) or, for ply/obj/vtu, a folder")
    export.add_argument("--format", choices=FORMATS, default=None,
                        help="output format (default: usd for a .usd* output, otherwise required)")
    export.add_argument("--frame-start", type=int, default=None, help="first frame (inclusive; default: the "
                                                                      "cache's first)")
    export.add_argument("--frame-end", type=int, default=None, help="last frame (inclusive; default: the last "
                                                                    "frame written)")
    export.add_argument("--no-colliders", action="store_true", help="USD: leave the colliders out")
    export.add_argument("--overwrite", action="store_true", help="replace existing output files")
    export.add_argument("--json", action="store_true", help="print the export report as JSON on stdout")
    inspect = sub.add_parser("inspect", help="what a shot cache holds: characters, frames, settings")
    inspect.add_argument("cache", help="shot cache (shot.h5, or the crowd run output folder holding it)")
    inspect.add_argument("--json", action="store_true", help="print the report as JSON on stdout")


def _output_format(args) -> str:
    from pathlib import Path

    from .usd_writer import USD_SUFFIXES

    usd_named = Path(args.output).suffix.lower() in USD_SUFFIXES
    if args.format is None:
        if not usd_named:
            raise ValueError(f"--format: give one of {', '.join(FORMATS)} (the output {args.output} is not a "
                             f"{'/'.join(USD_SUFFIXES)} file)")
        return "usd"
    if args.format == "usd" and not usd_named:
        raise ValueError(f"--output {args.output}: --format usd needs a file name ending in "
                         f"{', '.join(USD_SUFFIXES)}")
    if args.format != "usd" and usd_named:
        raise ValueError(f"--output {args.output}: --format {args.format} writes a folder of frame files, not a "
                         f"USD file (use --format usd or a folder name)")
    return args.format


def _export(args) -> int:
    fmt = _output_format(args)
    if fmt == "usd":
        from .usd_writer import write_usd

        report = write_usd(args.cache, args.output, frame_start=args.frame_start, frame_end=args.frame_end,
                           colliders=not args.no_colliders, overwrite=args.overwrite)
        what = f"{report['characters']} characters, {report['colliders']} colliders"
    else:
        from .mesh_sequence import write_sequence

        report = write_sequence(args.cache, args.output, format=fmt, frame_start=args.frame_start,
                                frame_end=args.frame_end, overwrite=args.overwrite)
        what = f"{report['characters']} characters, {report['files']} files"
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"crowd export: wrote {report['path']} ({fmt}): {what}, frames {report['frame_start']}.."
              f"{report['frame_end']} in {report['seconds']:.2f} s")
    for warning in report["warnings"]:
        print(f"crowd export: warning: {warning}", file=sys.stderr)
    return 0


def inspect_cache(path) -> dict:
    """What a shot cache holds: {"path", "format", "format_version", "shot", "fps", "frame_start",
    "frame_end", "frame_count", "frames_done", "frames_written" ([first, last] or None), "complete", "units",
    "up_axis", "characters" ([{name, asset, cycle, mode, vertex_count, face_count}]), "config" (a summary of
    the resolved scene), "extra_groups" ({group: [member names]} beyond ``characters``), "attributes" (the
    other root attributes: run information such as precision, threads, versions)}."""
    from .mesh_sequence import cache_file, character_names, open_shot_cache

    path = cache_file(path)
    with open_shot_cache(path) as f:
        a = f.attrs
        scene = json.loads(a["scene"])
        characters = []
        for name in character_names(f):
            g = f["characters"][name]
            characters.append({"name": name, **{k: str(g.attrs[k]) for k in ("asset", "cycle", "mode")},
                               "vertex_count": int(g["rest_points"].shape[0]),
                               "face_count": int(g["faces"].shape[0])})
        first, done = int(a["frame_start"]), int(a["frames_done"])
        extra = {key: sorted(f[key].keys()) if hasattr(f[key], "keys") else [] for key in f.keys()
                 if key != "characters"}
        attributes = {key: _attribute(a[key]) for key in sorted(a.keys()) if key not in KNOWN_ATTRIBUTES}
        return {"path": str(path), "format": str(a["format"]), "format_version": int(a["format_version"]),
                "shot": scene.get("shot", {}).get("name"), "fps": float(a["fps"]), "frame_start": first,
                "frame_end": int(a["frame_end"]), "frame_count": int(a["frame_count"]), "frames_done": done,
                "frames_written": [first, first + done - 1] if done else None, "complete": bool(a["complete"]),
                "units": str(a["units"]), "up_axis": str(a["up_axis"]), "characters": characters,
                "config": _config_summary(scene), "extra_groups": extra,
                "attributes": attributes}


def _attribute(value):
    """An HDF5 attribute as JSON data (JSON text decoded, numpy scalars as Python numbers)."""
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        value = value.item()
    elif hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except ValueError:
            return value
    return value


def _config_summary(scene: dict) -> dict:
    solver = scene.get("solver", {})
    colliders = [c.get("kind") for c in scene.get("colliders", [])]
    return {"scene": scene.get("path"), "seed": scene.get("shot", {}).get("seed"),
            "scene_frames": [scene.get("shot", {}).get("frame_start"), scene.get("shot", {}).get("frame_end")],
            **{k: solver.get(k) for k in ("arch", "precision", "cfl", "gravity", "contact", "contact_friction")},
            "layouts": len(scene.get("layouts", [])), "colliders": colliders}


def format_inspect(r: dict) -> str:
    written = "none" if r["frames_written"] is None else f"{r['frames_written'][0]}..{r['frames_written'][1]}"
    c = r["config"]
    colliders = ", ".join(map(str, c["colliders"])) or "none"
    lines = [f"{r['path']}: shot {r['shot']!r}, {len(r['characters'])} characters, {r['fps']:g} fps, "
             f"{r['units']}, {r['up_axis']} up",
             f"  frames {r['frame_start']}..{r['frame_end']}: {r['frames_done']} of {r['frame_count']} written "
             f"({written}), {'complete' if r['complete'] else 'INCOMPLETE'}",
             f"  config: scene {c['scene']}, seed {c['seed']}, {c['arch']} {c['precision']}, cfl {c['cfl']}, "
             f"gravity {c['gravity']}, contact {c['contact']}, colliders: {colliders}",
             "  character            asset            cycle        mode        vertices      faces"]
    for ch in r["characters"]:
        lines.append(f"  {ch['name']:<20} {ch['asset']:<16} {ch['cycle']:<12} {ch['mode']:<10} "
                     f"{ch['vertex_count']:9,} {ch['face_count']:10,}")
    for group, members in r["extra_groups"].items():
        listing = (", ".join(members) if len(members) <= LISTED_MEMBERS else
                   f"{len(members)} members ({members[0]} .. {members[-1]})")
        lines.append(f"  group {group}/: {listing or '(empty)'}")
    for key, value in r["attributes"].items():
        text = json.dumps(value)
        lines.append(f"  {key}: {text if len(text) <= 100 else text[:97] + '...'}")
    return "\n".join(lines)


def _inspect(args) -> int:
    report = inspect_cache(args.cache)
    print(json.dumps(report, indent=2) if args.json else format_inspect(report))
    return 0


COMMANDS = {"export": _export, "inspect": _inspect}
