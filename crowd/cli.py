"""The ``crowd`` command line (also ``python -m crowd``).

``main(argv)`` returns an exit status, so DCC hosts (hython, Blender's ``--`` arguments) and tests call it
directly. User errors print one clear line and exit 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from cycles.files import MissingExtraError as CycleMissingExtraError

from .outputs import DiskFullError, MissingExtraError, OutputExistsError
from .run_checks import SimulationBlowUp

USER_ERRORS = (ValueError, OutputExistsError, PermissionError, FileNotFoundError, FileExistsError, MissingExtraError,
               DiskFullError, CycleMissingExtraError)
#: Exit statuses (docs/reliability.md): 0 done, 1 failed (a bug: the message asks for --debug), 2 a user error
#: (bad input, existing outputs, a missing extra, a full disk), 3 the simulation blew up, 130 interrupted.
EXIT_INTERRUPTED = 130

#: Commands defined in their own modules. Each module has ``add_parsers(sub)`` (adds its subcommands to the
#: argparse subparsers) and ``COMMANDS`` ({command name: handler(args) -> exit status}); both must import
#: nothing heavy at module level.
COMMAND_MODULES = ("crowd.export_cli", "crowd.preview_cli", "crowd.diff_cli", "crowd.paint_cli")


def _command_modules():
    import importlib

    return [importlib.import_module(name) for name in COMMAND_MODULES]


def _add_backend_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", choices=["cpu", "cuda"], default="cpu", help="Taichi backend")
    parser.add_argument("--precision", choices=["f32", "f64"], default="f64", help="floating-point precision")
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="crowd", description="Crowd and secondary-motion simulator (tet FEM).")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr")
    parser.add_argument("--keep-cores-awake", action="store_true",
                        help="spin the idle cores at idle priority while the command runs: on virtual machines whose "
                             "idle vCPUs halt, small shots run up to 3x faster; large ones slower (crowd/awake.py)")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the built-in demo shot (a jelly figure dropped on the ground)",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    demo.add_argument("-o", "--output", default="out/demo", help="output folder")
    demo.add_argument("--frames", type=int, default=36, help="frames to simulate (24 fps)")
    demo.add_argument("--overwrite", action="store_true", help="replace the frames of an earlier run")
    _add_backend_options(demo)
    _add_secondary_parser(sub)
    run = sub.add_parser("run", help="simulate a crowd shot from a scene file",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    run.add_argument("scene", help="scene file (TOML, docs/scenes.md)")
    run.add_argument("-o", "--output", default=None, help="output folder (default: the scene's [output] folder)")
    run.add_argument("--overwrite", action="store_true", help="replace an earlier run's outputs")
    run.add_argument("--resume", action="store_true",
                     help="continue an interrupted run in the output folder from its last checkpoint")
    run.add_argument("--from-frame", type=int, default=None,
                     help="re-simulate the output folder's cache from the checkpoint at or before this frame "
                          "with the scene as edited now, keeping the earlier frames (a new take)")
    run.add_argument("--frame-start", type=int, default=None, help="first frame (inclusive)")
    run.add_argument("--frame-end", type=int, default=None, help="last frame (inclusive)")
    run.add_argument("--obj", action="store_true", help="also write <character>_####.obj per frame")
    run.add_argument("--cache-dir", default=None, help="asset cache (default: the scene's solver.cache)")
    run.add_argument("--arch", choices=["cpu", "cuda"], default=None, help="override solver.arch")
    run.add_argument("--precision", choices=["f32", "f64"], default=None, help="override solver.precision")
    run.add_argument("--threads", type=int, default=None,
                     help="CPU threads (default: solver.threads, or all cores shared out between the ranks)")
    run.add_argument("--ranks", type=int, default=None,
                     help="run on N MPI ranks (mpiexec -n N; docs/cluster.md); under your own mpiexec or srun "
                          "leave it out")
    validate = sub.add_parser("validate", help="check a scene file without simulating")
    validate.add_argument("scene", help="scene file (TOML)")
    check = sub.add_parser("check", help="report where the animation alone penetrates colliders or other "
                                         "characters, frame by frame (no simulation)",
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    check.add_argument("scene", help="scene file (TOML)")
    check.add_argument("--frame-start", type=int, default=None, help="first frame (inclusive)")
    check.add_argument("--frame-end", type=int, default=None, help="last frame (inclusive)")
    check.add_argument("--tolerance", type=float, default=0.01, help="ignore penetrations up to this depth [m]")
    check.add_argument("--cache-dir", default=None, help="asset cache (default: the scene's solver.cache)")
    layout = sub.add_parser("layout", help="write a scene file from cycle libraries and a layout recipe",
                            formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    layout.add_argument("--library", action="append", default=[], required=True,
                        help="cycle library: a folder, or builtin:round / builtin:tall / builtin:stout (repeat)")
    layout.add_argument("--count", type=int, required=True, help="number of characters")
    layout.add_argument("--layout", choices=["grid", "scatter", "ring"], default="scatter", help="layout kind")
    layout.add_argument("--seed", type=int, default=0, help="seed of the layout and variation")
    layout.add_argument("--spacing", type=float, default=1.2, help="grid spacing / scatter region scale [m]")
    layout.add_argument("--min-spacing", type=float, default=1.0, help="scatter: minimum distance [m]")
    layout.add_argument("--radius", type=float, default=None, help="ring radius [m] (default from the count)")
    layout.add_argument("--tags", nargs="*", default=[], help="cycle tags the characters' cycles must have")
    layout.add_argument("--frames", type=int, default=48, help="frames in the shot")
    layout.add_argument("--fps", type=float, default=24.0, help="frames per second")
    layout.add_argument("--no-ground", action="store_true", help="do not add a ground plane")
    layout.add_argument("--name", default="crowd", help="shot and layout name")
    layout.add_argument("-o", "--output", required=True, help="scene file to write (.toml)")
    layout.add_argument("--overwrite", action="store_true", help="replace an existing scene file")
    sub.add_parser("info", help="versions, backends and the built-in assets")
    for module in _command_modules():
        module.add_parsers(sub)
    return parser


def _add_secondary_parser(sub) -> None:
    from .secondary import SecondarySettings

    d = SecondarySettings()
    sec = sub.add_parser("secondary", help="add secondary motion to one animated character",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                         description="Simulate a character's secondary motion while it follows its animation's "
                                     "poses and global placement. Writes surface.h5 (and report.json) to OUTPUT.")
    sec.add_argument("character", help="tet mesh (.msh, .vtu, .mesh; its boundary is the surface) or surface "
                                       "(.obj, .ply, .off, .stl; tet-meshed and embedded)")
    sec.add_argument("animation", help="per-frame surface positions: .npz with 'frames' and 'fps', a "
                                       "name.####.obj sequence (needs --fps), or a cycle file (.h5, .usd)")
    sec.add_argument("-o", "--output", required=True, help="output folder")
    sec.add_argument("--fps", type=float, default=None, help="frame rate of the animation (overrides the file)")
    sec.add_argument("--overwrite", action="store_true", help="replace an earlier run's outputs")
    sec.add_argument("--obj", action="store_true", help="also write surface.####.obj per frame")
    sec.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    sec.add_argument("--youngs-modulus", type=float, default=d.youngs_modulus, help="soft Young's modulus E [Pa]")
    sec.add_argument("--poisson-ratio", type=float, default=d.poisson_ratio, help="Poisson ratio")
    sec.add_argument("--density", type=float, default=d.density, help="density [kg/m^3]")
    sec.add_argument("--damping", type=float, default=d.damping, help="Rayleigh damping k_R [s]")
    sec.add_argument("--target-stiffness", type=float, default=d.target_stiffness,
                     help="target spring stiffness per unit mass [1/s^2]")
    sec.add_argument("--target-damping", type=float, default=d.target_damping,
                     help="target spring damping per unit mass [1/s]")
    sec.add_argument("--no-rest-state", action="store_true", help="do not let the rest shape follow the pose")
    sec.add_argument("--volume", action="store_true", help="conserve nodal volumes (Irving 2007 projection)")
    sec.add_argument("--interpolation", choices=["catmull_rom", "linear"], default=d.interpolation,
                     help="time interpolation of the animation")
    sec.add_argument("--gravity", type=float, default=0.0,
                     help="gravity [m/s^2] along -y (0: the animation carries the weight)")
    sec.add_argument("--edge-length", type=float, default=None, help="tet edge length [m] for surface characters")
    sec.add_argument("--paint", default=None, help="TOML paint file (docs/secondary.md)")
    sec.add_argument("--cache-dir", default=None, help="where tet meshes of surface characters are cached "
                                                       "(default: OUTPUT/../.crowd-cache)")
    _add_backend_options(sec)


def _run_demo(args) -> int:
    from fem import backend

    from .demo import DemoSettings, format_summary, run_demo

    if args.frames < 2:
        raise ValueError(f"--frames: expected at least 2, got {args.frames}")
    backend.init(arch=args.arch, precision=args.precision, threads=args.threads)
    summary = run_demo(args.output, settings=DemoSettings(frames=args.frames), overwrite=args.overwrite)
    print(format_summary(summary, args.output))
    return 0


def _run_secondary(args) -> int:
    import json
    from pathlib import Path

    from fem import backend

    from .paint_file import read_paint_file
    from .secondary import SecondarySettings, format_report, run_secondary

    if args.edge_length is not None and not args.edge_length > 0.0:
        raise ValueError(f"--edge-length: expected a length > 0 [m], got {args.edge_length}")
    if args.fps is not None and not args.fps > 0.0:
        raise ValueError(f"--fps: expected a frame rate > 0, got {args.fps}")
    settings = SecondarySettings(
        youngs_modulus=args.youngs_modulus, poisson_ratio=args.poisson_ratio, density=args.density,
        damping=args.damping, target_stiffness=args.target_stiffness, target_damping=args.target_damping,
        rest_state=not args.no_rest_state, interpolation=args.interpolation, volume=args.volume,
        gravity=(0.0, -args.gravity, 0.0), edge_length=args.edge_length,
        paint=read_paint_file(args.paint) if args.paint else {})
    backend.init(arch=args.arch, precision=args.precision, threads=args.threads, quiet=args.json)
    cache_dir = Path(args.cache_dir) if args.cache_dir else Path(args.output).resolve().parent / ".crowd-cache"
    report = run_secondary(args.character, args.animation, args.output, settings=settings, fps=args.fps,
                           overwrite=args.overwrite, obj=args.obj, cache_dir=cache_dir)
    print(json.dumps(report, indent=2) if args.json else format_report(report, args.output))
    return 0


def _run_shot(args) -> int:
    from fem import backend

    from .scene import read_scene
    from .shot import run_shot

    scene = read_scene(args.scene)
    if args.cache_dir:
        from .config import check_folder_path

        check_folder_path(args.cache_dir, "--cache-dir")
    first = scene.shot.frame_start if args.frame_start is None else args.frame_start
    last = scene.shot.frame_end if args.frame_end is None else args.frame_end
    if not scene.shot.frame_start <= first < last <= scene.shot.frame_end:
        raise ValueError(f"--frame-start/--frame-end: expected {scene.shot.frame_start} <= start < end <= "
                         f"{scene.shot.frame_end} (the scene's inclusive range), got {first} and {last}")
    if args.ranks is not None:
        return _launch_ranks(args)
    backend.init(arch=args.arch or scene.solver.arch, precision=args.precision or scene.solver.precision,
                 threads=args.threads or scene.solver.threads or _threads_per_rank())
    try:
        summary = run_shot(scene, args.output, overwrite=args.overwrite, resume=args.resume,
                           from_frame=args.from_frame, cache_dir=args.cache_dir, frame_start=first, frame_end=last,
                           obj=args.obj or None)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(_interrupted_message(args, scene, first), file=sys.stderr)
        return EXIT_INTERRUPTED
    if summary is not None:  # None on MPI ranks other than 0, which print nothing
        print(format_shot_summary(summary, args.output or scene.output.folder))
    return 0


def _threads_per_rank() -> int | None:
    """Under mpiexec with several ranks on this node and no thread count given: the cores shared out between
    the node's ranks (one thread each at least), so ranks do not oversubscribe the cores. None otherwise."""
    from .distributed import launched_size

    local = os.environ.get("MPI_LOCALNRANKS") or os.environ.get("OMPI_COMM_WORLD_LOCAL_SIZE")
    if launched_size() <= 1:
        return None
    per_node = int(local) if local and local.isdigit() else launched_size()
    return max(1, (os.cpu_count() or 1) // per_node)


def _launch_ranks(args) -> int:
    """``crowd run --ranks N``: the same command under ``mpiexec -n N`` (the mpiexec next to this Python, from
    the mpich wheel of the mpi extra, else the first on PATH)."""
    import shutil
    import subprocess
    from pathlib import Path

    if args.ranks < 1:
        raise ValueError(f"--ranks: expected a rank count >= 1, got {args.ranks}")
    local = Path(sys.executable).with_name("mpiexec")
    mpiexec = str(local) if local.exists() else shutil.which("mpiexec")
    if mpiexec is None:
        raise MissingExtraError("--ranks needs mpiexec and mpi4py: pip install 'crowdsim[mpi]' (mpi4py with the "
                                "mpich wheel), or run under your cluster's mpiexec / srun")
    argv = list(args.argv)
    if "--ranks" in argv:
        k = argv.index("--ranks")
        del argv[k:k + 2]
    else:
        argv = [a for a in argv if not a.startswith("--ranks=")]
    return subprocess.call([mpiexec, "-n", str(args.ranks), sys.executable, "-m", "crowd", *argv])


def _interrupted_message(args, scene, first: int) -> str:
    """After Ctrl-C in ``crowd run`` (the cache is closed by then): what was written and how to resume."""
    import shlex
    from pathlib import Path

    from .run_checks import cache_holds
    from .shot_cache import read_checkpoint, read_shot_cache

    folder = args.output or scene.output.folder
    cache = Path(folder) / "shot.h5"
    if not cache.is_file():
        return "crowd run: interrupted before the first frame was written; nothing to resume (run it again)"
    try:
        if read_shot_cache(cache)["complete"]:  # interrupted while building, before the new run wrote anything
            return f"crowd run: interrupted before the first frame was written; {cache} is an earlier, complete run"
        checkpoint = read_checkpoint(cache)
    except (OSError, ValueError, KeyError):
        checkpoint = None
    since = "from the start (no checkpoint yet)" if checkpoint is None else \
        f"from the checkpoint after frame {first + int(checkpoint['index'])}"
    options = [f"--{name.replace('_', '-')} {value}" for name, value in
               (("frame_start", args.frame_start), ("frame_end", args.frame_end), ("arch", args.arch),
                ("precision", args.precision), ("threads", args.threads), ("cache_dir", args.cache_dir))
               if value is not None]
    command = " ".join(["crowd run", shlex.quote(str(args.scene)), "--resume", "-o", shlex.quote(str(folder))]
                       + options + (["--obj"] if args.obj else []))
    return (f"crowd run: interrupted; {cache_holds(cache, first)}; continue with: {command} (it resumes "
            f"{since})")


def _energy_line(s: dict) -> str:
    e = s.get("energy") or {}
    start, end = e.get("start") or {}, e.get("end") or {}
    return (f"  energy [J]: kinetic {start.get('kinetic', 0.0):.4g} -> {end.get('kinetic', 0.0):.4g} "
            f"(max {e.get('max_kinetic', 0.0):.4g}), elastic {start.get('elastic', 0.0):.4g} -> "
            f"{end.get('elastic', 0.0):.4g}")


def format_shot_summary(s: dict, folder) -> str:
    lines = [f"crowd run: {s['shot']}: {s['characters']} characters, {s['tets']:,} tets, frames {s['frame_start']}"
             f"..{s['frame_end']} in {s['substeps']:,} substeps: {s['simulate_seconds']:.1f} s "
             f"({s['seconds_per_frame']:.2f} s/frame, build {s['build_seconds']:.1f} s)",
             f"  contacts between characters: {s['contacts']:,} vertex contacts, deepest {s['max_contact_depth']:.3g} m",
             _energy_line(s),
             "  character            asset            cycle     mode        moved [m]   max local dev [m]"]
    for c in s["per_character"]:
        lines.append(f"  {c['name']:<20} {c['asset']:<16} {c['cycle']:<9} {c['mode']:<10} {c['displacement']:9.3f}"
                     f"   {c['max_local_deviation']:9.3f}")
    if s.get("take", 1) > 1:
        after = s.get("resumed_after_frame")
        kept = f"frames up to {after} kept, later ones" if after is not None else "every frame"
        lines.append(f"  take {s['take']}: {kept} re-simulated with the scene as it is now")
    elif s.get("resumed_after_frame") is not None:
        lines.append(f"  resumed after frame {s['resumed_after_frame']} (its checkpoint); earlier frames kept")
    lines.append(f"  wrote shot.h5, scene.resolved.json and summary.json to {folder}")
    return "\n".join(lines)


def _validate(args) -> int:
    from .resolve import check_scene
    from .scene import read_scene

    scene = read_scene(args.scene)
    count = len(check_scene(scene))
    _validate_first_frame(scene)
    print(f"{args.scene}: valid: {count} characters ({len(scene.characters)} placed, {len(scene.layouts)} "
          f"layouts), {len(scene.colliders)} colliders, frames {scene.shot.frame_start}..{scene.shot.frame_end} at "
          f"{scene.shot.fps:g} fps")
    return 0


def _validate_first_frame(scene) -> None:
    """Read what the characters use (their cycles, the mesh colliders) and place them at the first frame:
    bad cycle files and overlapping initial placements are errors here, before anything is meshed."""
    from pathlib import Path

    from .check import kinematic_check
    from .config import ConfigError
    from .run_checks import OVERLAP_TOLERANCE, overlap_error

    first = scene.shot.frame_start
    try:
        names, found, _ = kinematic_check(scene, cache_dir=Path(scene.path).parent / scene.solver.cache,
                                          frame_start=first, frame_end=first, tolerance=OVERLAP_TOLERANCE)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{scene.path}: {exc}") from None
    overlap = overlap_error(scene.path, names, found)
    if overlap:
        raise ConfigError(overlap)


def _check(args) -> int:
    from pathlib import Path

    from .check import format_check, kinematic_check
    from .scene import read_scene

    scene = read_scene(args.scene)
    if not (args.tolerance >= 0.0):
        raise ValueError(f"--tolerance: expected a depth >= 0 [m], got {args.tolerance}")
    cache = Path(args.cache_dir) if args.cache_dir else Path(scene.path).parent / scene.solver.cache
    names, found, first = kinematic_check(scene, cache_dir=cache, frame_start=args.frame_start,
                                          frame_end=args.frame_end, tolerance=args.tolerance)
    print(format_check(names, found, first, len(scene.colliders)))
    return 0


def _layout(args) -> int:
    from .resolve import check_scene
    from .scene import read_scene
    from .scene_writer import layout_scene_text, write_layout_scene

    text = layout_scene_text(libraries=args.library, count=args.count, layout=args.layout, seed=args.seed,
                             name=args.name, frames=args.frames, fps=args.fps, spacing=args.spacing,
                             radius=args.radius, min_spacing=args.min_spacing, tags=args.tags,
                             ground=not args.no_ground)
    path = write_layout_scene(args.output, text, overwrite=args.overwrite)
    characters = check_scene(read_scene(path))  # the written file must be a valid scene
    print(f"crowd layout: wrote {path} ({len(characters)} characters, {args.layout}, seed {args.seed}); "
          f"run it with: crowd run {path}")
    return 0


def _info(args) -> int:
    import importlib.metadata as metadata
    import platform

    from cycles import BUILTIN_CYCLES, BUILTIN_VARIANTS

    packages = ["crowdsim", "taichi", "numpy", "meshio", "trimesh", "python-fcl", "h5py", "cholespy", "usd-core"]
    versions = []
    for name in packages:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{name} (not installed)")
    print(f"crowd: Python {platform.python_version()} on {platform.system()} {platform.machine()}")
    print("  " + ", ".join(versions))
    print("  backends: cpu (default), cuda with --arch cuda where a CUDA device and driver are present")
    print(f"  built-in characters: {', '.join('builtin:' + v for v in BUILTIN_VARIANTS)}; cycles: "
          f"{', '.join(BUILTIN_CYCLES)}")
    print("  commands: demo, secondary, run, validate, check, layout, info, export, inspect, preview, diff, "
          "paint-preview (crowd COMMAND --help)")
    return 0


def main(argv: list[str] | None = None) -> int:
    # Taichi prints a banner on stdout when imported; stdout belongs to the command's output (--json).
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        commands = {"demo": _run_demo, "secondary": _run_secondary, "run": _run_shot,
                    "validate": _validate, "check": _check, "layout": _layout, "info": _info}
        for module in _command_modules():
            commands.update(module.COMMANDS)
        if args.keep_cores_awake:
            from .awake import keep_cores_awake

            with keep_cores_awake():
                return commands[args.command](args)
        return commands[args.command](args)
    except USER_ERRORS as exc:
        if args.debug:
            raise
        print(f"crowd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except SimulationBlowUp as exc:
        if args.debug:
            raise
        print(f"crowd {args.command}: simulation blew up: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"crowd {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - anything else is a bug or a simulation failure; say so plainly
        if args.debug:
            raise
        print(f"crowd {args.command}: failed: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 1
