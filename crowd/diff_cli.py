"""``crowd diff A B``: how two shot caches differ, per character and per frame, as a table (or JSON), a plot,
and A and B rendered side by side with the same camera (``docs/diff.md``).

Exit status as ``diff(1)``: 0 when the caches are identical (within ``--tolerance``), 1 when they differ, 2 on
trouble (a user error, or any failure). A plug-in of :mod:`crowd.cli`; nothing heavy is imported at module
level (h5py when the command runs, taichi only for ``--side-by-side``, matplotlib only for ``--plot``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

#: Exit statuses, as diff(1).
SAME, DIFFERENT, TROUBLE = 0, 1, 2


def add_parsers(sub) -> None:
    from .preview_cli import add_camera_options

    p = sub.add_parser("diff", help="compare two shot caches per character and frame (exit 0 same, 1 different)",
                       description="Compare shot cache B against A (two takes of a shot): per character and "
                                   "common frame, the max and RMS distance between corresponding surface vertices "
                                   "and where the max is. Exit status 0: identical (within --tolerance), "
                                   "1: different, 2: trouble (docs/diff.md).")
    p.add_argument("a", metavar="A", help="shot cache (shot.h5, or the crowd run output folder holding it)")
    p.add_argument("b", metavar="B", help="the shot cache to compare against A")
    p.add_argument("--characters", nargs="+", default=None, metavar="NAME",
                   help="compare only these characters (default: all; both caches must have the same ones)")
    p.add_argument("--frame-start", type=int, default=None, metavar="FRAME",
                   help="first frame (inclusive; default: the first frame both caches hold)")
    p.add_argument("--frame-end", type=int, default=None, metavar="FRAME",
                   help="last frame (inclusive; default: the last frame both caches hold)")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="METRES",
                   help="distances up to this count as identical [m] (default 0: bit-exact positions)")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.add_argument("--per-frame", action="store_true", help="also list every frame of every character")
    p.add_argument("--plot", default=None, metavar="PNG", help="write the max and RMS distance against frame here")
    p.add_argument("--plot-size", type=int, nargs=2, default=(1200, 800), metavar=("W", "H"),
                   help="plot size [pixels] (default 1200 800)")
    p.add_argument("--side-by-side", default=None, metavar="OUT",
                   help="render A (left) and B (right) with one camera: OUT.mp4, OUT.png (one still) or a folder")
    p.add_argument("--still", type=int, default=None, metavar="FRAME",
                   help="side by side: render only this frame (a .png or folder)")
    p.add_argument("--width", type=int, default=640, help="side by side: width of each view [pixels] (default 640)")
    p.add_argument("--height", type=int, default=360, help="side by side: height [pixels] (default 360)")
    add_camera_options(p, framing="both shots", centre="both shots")
    p.add_argument("--overwrite", action="store_true", help="replace existing plot and side-by-side files")


def _diff(args) -> int:
    from .cli import USER_ERRORS

    try:
        return _run(args)
    except USER_ERRORS:
        raise
    except Exception as exc:  # noqa: BLE001 - status 1 means "different" here, so a failure must say 2
        if args.debug:
            raise
        print(f"crowd diff: failed: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return TROUBLE


def _check_options(args) -> None:
    if not args.tolerance >= 0.0:
        raise ValueError(f"--tolerance: expected a distance >= 0 [m], got {args.tolerance}")
    for option, value in (("--width", args.width), ("--height", args.height), ("--plot-size", min(args.plot_size))):
        if not 8 <= value <= 16384:
            raise ValueError(f"{option}: expected a size in [8, 16384] pixels, got {value}")
    if args.plot is not None:
        plot = Path(args.plot)
        if plot.suffix.lower() != ".png":
            raise ValueError(f"--plot {plot}: expected a .png file")
        _refuse_existing([plot], args.overwrite, "--plot")
    if args.side_by_side is None:
        if args.still is not None:
            raise ValueError("--still: renders a side-by-side frame; give --side-by-side OUT.png or a folder")
        return
    kind = side_by_side_kind(args.side_by_side)
    if kind == "mp4" and args.still is not None:
        raise ValueError(f"--still {args.still}: writes one PNG; give --side-by-side FRAME.png or a folder "
                         f"instead of {args.side_by_side}")
    if kind == "mp4" and args.height % 2:
        raise ValueError(f"--height: an MP4 (yuv420p) needs an even size, got {args.height}")
    if kind != "folder":
        _refuse_existing([Path(args.side_by_side)], args.overwrite, "--side-by-side")


def _run(args) -> int:
    from .diff import diff_caches, format_diff, plot_diff

    _check_options(args)
    diff = diff_caches(args.a, args.b, frame_start=args.frame_start, frame_end=args.frame_end,
                       characters=args.characters)
    report = diff.report(tolerance=args.tolerance, per_frame=args.per_frame)
    messages = []
    if args.plot is not None:
        plot = plot_diff(diff, args.plot, width=args.plot_size[0], height=args.plot_size[1],
                         tolerance=args.tolerance)
        report["plot"] = plot["path"]
        messages.append(f"crowd diff: wrote {plot['path']} ({plot['frames']} frames, {plot['characters']} "
                        f"characters)")
    if args.side_by_side is not None:
        numbers = _side_by_side_frames(diff, args)
        notes, marks = _frame_marks(diff, args.tolerance)
        s = render_side_by_side(diff.path_a, diff.path_b, args.side_by_side, numbers, width=args.width,
                                height=args.height, eye=args.camera_eye, target=args.camera_target, fov=args.fov,
                                notes=notes, marks=marks, overwrite=args.overwrite)
        report["side_by_side"] = {k: s[k] for k in ("output", "kind", "frames", "width", "height")}
        count = len(s["frames"])
        messages.append(f"crowd diff: wrote {s['output']} ({s['kind']}, {count} frame{'s' * (count != 1)} "
                        f"{s['frames'][0]}..{s['frames'][-1]}, {s['width']}x{s['height']}; render "
                        f"{s['render_seconds'] / count:.3f} s/frame)")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_diff(diff, tolerance=args.tolerance, per_frame=args.per_frame))
        for message in messages:
            print(message)
    return SAME if diff.identical(args.tolerance) else DIFFERENT


def _frame_marks(diff, tolerance: float) -> tuple[dict, dict]:
    """Per compared frame: the note on B ("MAX 0.012 M") and, where the caches differ by more than
    ``tolerance``, B's position [m] (3,) of the vertex that moved most (over all characters)."""
    import numpy as np

    notes, marks = {}, {}
    for k, frame in enumerate(diff.frames.tolist()):
        column = diff.max_distance[:, k]
        if not len(column):
            continue
        c = int(np.argmax(column))
        notes[frame] = f"MAX {column[c]:.3g} M"
        if not column[c] <= tolerance and np.isfinite(column[c]):
            marks[frame] = diff.max_position[c, k] + diff.max_offset[c, k]
    return notes, marks


def _side_by_side_frames(diff, args) -> list[int]:
    """--still, else a .png shows the frame where the caches differ most, else every compared frame."""
    frames = diff.frames.tolist()
    if args.still is not None:
        if args.still not in frames:
            raise ValueError(f"--still {args.still}: the compared frames are {frames[0]}..{frames[-1]}")
        return [args.still]
    if side_by_side_kind(args.side_by_side) == "png":
        worst = diff.worst()
        return [worst["worst_frame"] if worst is not None else frames[0]]
    return frames


# -- rendering A and B side by side -----------------------------------------------------------------------------

#: The circle round the vertex that moved most, on B: radius per label scale [pixels]; white inside black, so
#: it shows on every palette hue and on the ground (nothing else in a view is pure white or black).
MARK_RADIUS = 7


def side_by_side_kind(output) -> str:
    """"mp4", "png" (one still) or "folder" (frame_####.png), from the path's suffix."""
    suffix = Path(output).suffix.lower()
    if suffix in (".mp4", ".png"):
        return suffix[1:]
    if suffix:
        raise ValueError(f"--side-by-side {output}: expected a .mp4 or .png file or a folder, got a {suffix} file")
    return "folder"


def _refuse_existing(paths, overwrite: bool, option: str) -> None:
    taken = [p for p in paths if p.exists()]
    if taken and not overwrite:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise FileExistsError(f"{taken[0]}: already exists{more}; pass --overwrite to replace it ({option})")


def cache_label(path) -> str:
    """A short name of a cache for the burnt-in label: ``folder/shot.h5`` (takes are usually each a
    ``crowd run`` folder's ``shot.h5``), in the built-in font's characters (others become ``_``)."""
    from .render.font import GLYPHS

    path = Path(path).resolve()
    text = f"{path.parent.name}/{path.name}" if path.parent.name else path.name
    return "".join(c if c.upper() in GLYPHS else "_" for c in text)


def _burn_labels(image, lines) -> None:
    """Burn ``lines`` of text into the top-left corner of ``image`` (H, W, 3) uint8, one under the other, each
    cut to the image's width."""
    from .render.font import GLYPH_WIDTH, burn_text
    from .render.preview import label_scale

    scale = label_scale(image.shape[0])
    fits = max(1, (image.shape[1] - 6 * scale) // ((GLYPH_WIDTH + 1) * scale))
    y = 2 * scale
    for text in lines:
        text = text if len(text) <= fits else "..." + text[len(text) - fits + 3:]
        y = burn_text(image, text, x=2 * scale, y=y, scale=scale)[3] + scale


def mark_circle(image, x: float, y: float, *, radius: float, thickness: float, colour=(255, 255, 255)) -> None:
    """Draw a circle of ``radius`` pixels centred on the continuous pixel position (x, y) into ``image``
    (H, W, 3) uint8 in place (pixel centres within ``thickness / 2`` of it); nothing outside the image."""
    import numpy as np

    rows, cols = np.mgrid[0:image.shape[0], 0:image.shape[1]]
    ring = np.abs(np.hypot(cols + 0.5 - x, rows + 0.5 - y) - radius) <= 0.5 * thickness
    image[ring] = colour


def render_side_by_side(a, b, output, frame_numbers, *, width: int = 640, height: int = 360, eye=None,
                        target=None, fov: float = 40.0, notes=None, marks=None, overwrite: bool = False) -> dict:
    """Render shot caches ``a`` (left) and ``b`` (right) at ``frame_numbers`` with one camera (the automatic
    one over both caches' bounds, or ``eye``/``target`` [m]) into ``output`` (.mp4 at A's fps, .png: the first
    frame, or a folder of frame_####.png); each view is width x height pixels, labelled "A name" / "B name"
    and the frame number, plus ``notes[frame]`` on B, and a circle on B round ``marks[frame]`` (a world
    position [m] (3,)). Returns {output, kind, frames, width (of the whole image), height, render_seconds}."""
    import time

    import numpy as np

    from .render.camera import project
    from .render.png import write_png
    from .render.preview import label_scale, make_camera, require
    from .render.renderer import Renderer
    from .render.shot_scene import ShotFrames, ShotScene

    output, kind = Path(output), side_by_side_kind(output)
    if kind == "png":
        frame_numbers = list(frame_numbers)[:1]
    targets = [output / f"frame_{n:04d}.png" for n in frame_numbers] if kind == "folder" else [output]
    if kind == "folder" and output.exists() and not output.is_dir():
        raise FileExistsError(f"--side-by-side {output}: exists and is not a folder")
    _refuse_existing(targets, overwrite, "--side-by-side")
    if not output.parent.is_dir():
        raise FileNotFoundError(f"--side-by-side {output}: folder {output.parent} does not exist")
    if kind == "mp4":  # the extra is checked before anything is rendered
        require("imageio.v2", "an MP4 side by side")
        require("imageio_ffmpeg", "an MP4 side by side")
    notes, marks = notes or {}, marks or {}
    scale = label_scale(height)
    with ShotFrames(a) as frames_a, ShotFrames(b) as frames_b:
        for frames in (frames_a, frames_b):
            outside = [n for n in frame_numbers if not frames.frame_start <= n <= frames.frame_end]
            if outside:
                raise ValueError(f"{frames.path}: frame {outside[0]} is not in the cache's written frames "
                                 f"{frames.frame_start}..{frames.frame_end}")
        (lower_a, upper_a), (lower_b, upper_b) = frames_a.bounds(), frames_b.bounds()
        bounds = (np.minimum(lower_a, lower_b), np.maximum(upper_a, upper_b))
        camera = make_camera(bounds, width, height, eye=eye, target=target, fov=fov)
        views = []
        for side, frames in (("A", frames_a), ("B", frames_b)):
            scene = ShotScene(frames, bounds=bounds)  # the same bounds: the same ground square under both
            renderer = Renderer(width, height)
            renderer.set_mesh(scene.faces, scene.face_material, scene.materials, vertex_count=scene.vertex_count)
            views.append((side, cache_label(frames.path), scene, renderer))

        def images():
            for n in frame_numbers:
                started = time.perf_counter()
                halves = []
                for side, label, scene, renderer in views:
                    renderer.set_materials(scene.materials_at(n))
                    image = renderer.render(scene.points(n), camera)
                    note = f"  {notes[n]}" if side == "B" and n in notes else ""
                    _burn_labels(image, [f"{side} {label}", f"FRAME {n}{note}"])
                    if side == "B" and n in marks:
                        (x, y), = project(camera, [marks[n]], width, height)[0]
                        mark_circle(image, x, y, radius=MARK_RADIUS * scale, thickness=1.5 * scale)
                        mark_circle(image, x, y, radius=(MARK_RADIUS + 1.5) * scale, thickness=1.5 * scale,
                                    colour=(0, 0, 0))
                    halves.append(image)
                yield np.concatenate(halves, axis=1), time.perf_counter() - started

        render_seconds = 0.0
        if kind == "mp4":
            from .render.movie import Movie

            with Movie(output, fps=frames_a.fps, purpose="an MP4 side by side") as movie:
                for image, seconds in images():
                    render_seconds += seconds
                    movie.append(image)
        else:
            if kind == "folder":
                output.mkdir(exist_ok=True)
            for (image, seconds), path in zip(images(), targets):
                render_seconds += seconds
                write_png(path, image)
    return {"output": str(output), "kind": kind, "frames": list(frame_numbers), "width": 2 * width,
            "height": height, "render_seconds": render_seconds}


COMMANDS = {"diff": _diff}
