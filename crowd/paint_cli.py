"""``crowd paint-preview``: render a character's painted parameter (after surface-to-interior diffusion and
brushes) on its surface and on a cut through its interior (``docs/paint-preview.md``). Imports nothing heavy
until the command runs."""

from __future__ import annotations


def add_parsers(sub) -> None:
    """Add the ``paint-preview`` subcommand to the argparse subparsers ``sub``."""
    p = sub.add_parser("paint-preview", help="render a painted parameter of a scene character to a PNG "
                                             "(surface and interior cut, before simulating)",
                       description="Paint one character of SCENE as the shot would (brushes, diffusion) and "
                                   "render the parameter as colours on its rest surface (front, back) and on a "
                                   "plane cut through its tets, with a colour bar; prints the value range.")
    p.add_argument("scene", help="scene file (TOML, docs/scenes.md)")
    p.add_argument("--character", required=True, help="character name (layout characters: <layout>_<i>, e.g. "
                                                      "crowd_03)")
    p.add_argument("--param", required=True, help="painted parameter, e.g. youngs_modulus or target_stiffness")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--width", type=int, default=1200, help="image width [pixels] (default 1200)")
    p.add_argument("--height", type=int, default=480, help="image height [pixels] (default 480)")
    p.add_argument("--cut-axis", choices=["x", "y", "z"], default="z",
                   help="normal of the cut plane; the cut is seen along it (default z)")
    p.add_argument("--cut-at", default="0.5",
                   help="where the plane cuts: a fraction of the tets' extent along the axis (0.5: the centre) "
                        "or a coordinate in metres with an m suffix (0.12m), in the character's own frame")
    p.add_argument("--range", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="values at the colour bar's ends (default: the parameter's min and max), e.g. to compare "
                        "characters; values beyond clip to the end colours")
    p.add_argument("--cache-dir", default=None, help="asset cache (default: the scene's solver.cache)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--json", action="store_true", help="print the summary (min, max, mean, files) as JSON")


def _paint_preview(args) -> int:
    import json

    from .paint_preview import format_summary, write_paint_preview

    summary = write_paint_preview(args.scene, args.output, character=args.character, parameter=args.param,
                                  width=args.width, height=args.height, cut_axis=args.cut_axis,
                                  cut_at=args.cut_at, value_range=args.range, overwrite=args.overwrite,
                                  cache_dir=args.cache_dir)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


COMMANDS = {"paint-preview": _paint_preview}
