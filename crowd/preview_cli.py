"""``crowd preview``: render a shot cache to an MP4, a PNG still or a folder of PNGs, and/or write the
diagnostics plot (``docs/preview.md``). Imports nothing heavy until the command runs."""

from __future__ import annotations



def add_camera_options(p, *, framing: str, centre: str) -> None:
    """--camera-eye, --camera-target and --fov on parser ``p`` (shared by the commands that render a cache);
    framing / centre: what the automatic camera frames and looks at, for the help."""
    p.add_argument("--camera-eye", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help=f"camera position [m] (default: a 3/4 elevated view framing {framing})")
    p.add_argument("--camera-target", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help=f"point the camera looks at [m] (default: the centre of {centre})")
    p.add_argument("--fov", type=float, default=40.0, help="vertical field of view [deg] (default 40)")


def add_parsers(sub) -> None:
    """Add the ``preview`` subcommand to the argparse subparsers ``sub``."""
    p = sub.add_parser("preview", help="render a shot cache to MP4 / PNG (headless, CPU) and plot diagnostics",
                       description="Render OUT/shot.h5 with a built-in z-buffer rasterizer: a colour per "
                                   "character, the colliders, a ground grid, the frame number burnt in.")
    p.add_argument("cache", help="shot cache written by crowd run (OUT/shot.h5)")
    p.add_argument("-o", "--output", default=None,
                   help="preview.mp4 (movie), frame.png (one still) or a folder (frame_####.png)")
    p.add_argument("--frame-start", type=int, default=None, help="first frame (inclusive; default: the first written)")
    p.add_argument("--frame-end", type=int, default=None, help="last frame (inclusive; default: the last written)")
    p.add_argument("--still", type=int, default=None, help="render only this frame (a .png or folder output)")
    p.add_argument("--width", type=int, default=1280, help="image width [pixels] (default 1280)")
    p.add_argument("--height", type=int, default=720, help="image height [pixels] (default 720)")
    add_camera_options(p, framing="the whole shot", centre="the shot")
    p.add_argument("--plot", default=None, help="also write the diagnostics plot to this PNG")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--follow", action="store_true",
                   help="render frames as a running shot writes them (a folder also gets latest.png; a .png is "
                        "replaced by each new frame; an .mp4 is finished when the shot ends)")
    p.add_argument("--poll", type=float, default=0.5, help="--follow: seconds between looks at the cache (0.5)")
    p.add_argument("--timeout", type=float, default=300.0,
                   help="--follow: stop after this many seconds without a new frame (default 300)")


def _preview(args) -> int:
    from pathlib import Path

    if args.output is None and args.plot is None:
        raise ValueError("-o/--output or --plot: give at least one (a .mp4, .png or folder; a plot .png)")
    for option, value in (("--width", args.width), ("--height", args.height)):
        if not 8 <= value <= 16384:
            raise ValueError(f"{option}: expected a size in [8, 16384] pixels, got {value}")
    if args.plot is not None:
        plot = Path(args.plot)
        if plot.suffix.lower() != ".png":
            raise ValueError(f"--plot {plot}: expected a .png file")
        if plot.exists() and not args.overwrite:
            raise FileExistsError(f"{plot}: already exists; pass --overwrite to replace it (--plot)")
    if args.follow:
        return _follow(args)
    if args.output is not None:
        from .render.preview import write_preview

        s = write_preview(args.cache, args.output, frame_start=args.frame_start, frame_end=args.frame_end,
                          still=args.still, width=args.width, height=args.height,
                          eye=args.camera_eye, target=args.camera_target, fov=args.fov,
                          overwrite=args.overwrite)
        count = len(s["frames"])
        print(f"crowd preview: wrote {s['output']} ({s['kind']}, {count} frame{'s' * (count != 1)} "
              f"{s['frames'][0]}..{s['frames'][-1]}, {s['width']}x{s['height']}; render "
              f"{s['render_seconds'] / count:.3f} s/frame, encode {s['encode_seconds'] / count:.3f} s/frame)")
    if args.plot is not None:
        from .diagnostics import plot_diagnostics

        d = plot_diagnostics(args.cache, args.plot)
        missing = f"; not in the cache: {', '.join(d['missing'])}" if d["missing"] else ""
        print(f"crowd preview: wrote {d['path']} ({d['frames']} frames: {', '.join(d['plotted'])}{missing})")
    return 0


def _follow(args) -> int:
    from .render.follow import follow_preview

    if args.output is None:
        raise ValueError("--follow: give -o/--output (a folder, a .png replaced by each frame, or an .mp4)")
    if args.still is not None or args.frame_start is not None or args.frame_end is not None:
        raise ValueError("--follow renders every frame as it is written: not with --still/--frame-start/--frame-end")
    for option, value in (("--poll", args.poll), ("--timeout", args.timeout)):
        if not value > 0.0:
            raise ValueError(f"{option}: expected seconds > 0, got {value}")

    def show(frame, path, complete):
        print(f"crowd preview: frame {frame} -> {path}", flush=True)

    s = follow_preview(args.cache, args.output, width=args.width, height=args.height, eye=args.camera_eye,
                       target=args.camera_target, fov=args.fov, poll=args.poll, timeout=args.timeout,
                       overwrite=args.overwrite, on_frame=None if args.quiet else show)
    count = len(s["frames"])
    how = {"complete": "the shot is complete", "timeout": f"no new frame for {args.timeout:g} s",
           "interrupted": "interrupted"}[s["stopped"]]
    print(f"crowd preview: followed {args.cache}: {count} frame{'s' * (count != 1)} rendered to {s['output']} "
          f"({how})")
    if args.plot is not None and count:
        from .diagnostics import plot_diagnostics

        d = plot_diagnostics(args.cache, args.plot)
        print(f"crowd preview: wrote {d['path']} ({d['frames']} frames: {', '.join(d['plotted'])})")
    return {"complete": 0, "timeout": 1, "interrupted": 130}[s["stopped"]]


COMMANDS = {"preview": _preview}
