"""The ``crowd`` command line (also ``python -m crowd``).

``main(argv)`` returns an exit status, so DCC hosts (hython, Blender's ``--`` arguments) and tests call it
directly. User errors print one clear line and exit 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys

from .outputs import OutputExistsError

USER_ERRORS = (ValueError, OutputExistsError, PermissionError, FileNotFoundError)


def _add_backend_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", choices=["cpu", "cuda"], default="cpu", help="Taichi backend")
    parser.add_argument("--precision", choices=["f32", "f64"], default="f64", help="floating-point precision")
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crowd", description="Crowd and secondary-motion simulator (tet FEM).")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the built-in demo shot (a jelly figure dropped on the ground)",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    demo.add_argument("-o", "--output", default="out/demo", help="output folder")
    demo.add_argument("--frames", type=int, default=36, help="frames to simulate (24 fps)")
    demo.add_argument("--overwrite", action="store_true", help="replace the frames of an earlier run")
    _add_backend_options(demo)
    return parser


def _run_demo(args) -> int:
    from fem import backend

    from .demo import DemoSettings, format_summary, run_demo

    if args.frames < 2:
        raise ValueError(f"--frames: expected at least 2, got {args.frames}")
    backend.init(arch=args.arch, precision=args.precision, threads=args.threads)
    summary = run_demo(args.output, settings=DemoSettings(frames=args.frames), overwrite=args.overwrite)
    print(format_summary(summary, args.output))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return {"demo": _run_demo}[args.command](args)
    except USER_ERRORS as exc:
        if args.debug:
            raise
        print(f"crowd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - anything else is a bug or a simulation failure; say so plainly
        if args.debug:
            raise
        print(f"crowd {args.command}: failed: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 1
