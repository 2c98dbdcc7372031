"""Secondary-motion mode: one character follows its animation's global placement; the FEM adds the rest.

Per output frame the animation's surface is extended to the tets (done once per authored frame by
:class:`crowd.targeting.TargetTrack`); per substep (CFL-sized) the target springs get the sampled target
positions and velocities at the substep's end, and the rest state the animation's local shape at its
middle. The run writes the simulated surface every frame and reports its deviation from the animation.

Gravity is off by default: in this mode the animation carries the character's weight (a held pose is matched
exactly instead of sagging by g / k below it); pass ``gravity`` to add it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .animation import Animation, load_animation
from .character import Character, load_character
from .run_checks import MAX_SUBSTEPS_PER_FRAME, body_blowup, body_state_error

log = logging.getLogger("crowd.secondary")

MATERIAL_FIELDS = ("youngs_modulus", "poisson_ratio", "density", "hardening_strain", "hardening_factor")
#: Painted per-tet parameters: the material's, the Rayleigh damping and the rest-state weight.
TET_PAINT = MATERIAL_FIELDS + ("damping", "rest_weight")
#: Painted per-vertex parameters: the target-spring gains.
VERTEX_PAINT = ("target_stiffness", "target_damping")
PAINTABLE = TET_PAINT + VERTEX_PAINT


@dataclass(frozen=True, kw_only=True)
class PaintSpec:
    """How one parameter is painted: optional per-surface-point values (``surface_values`` (surface_count,)
    or ``surface_attribute``, a vertex-data name of the character file), diffused into the interior, then
    ``brushes`` (:class:`fem.paint.Brush`) in order. Without surface values the base is the setting's value."""

    surface_values: np.ndarray | None = None
    surface_attribute: str | None = None
    brushes: tuple = ()


@dataclass(frozen=True, kw_only=True)
class SecondarySettings:
    """Settings of a secondary-motion run (SI units).

    Material: the spline-hardening corotated flesh (youngs_modulus E [Pa] of the soft regime, poisson_ratio,
    density [kg/m^3], hardening_strain h, hardening_factor k), Rayleigh ``damping`` k_R [s]. Targeting:
    ``target_stiffness`` [1/s^2] and ``target_damping`` [1/s] per unit mass (a spring of angular frequency
    sqrt(k); the defaults, 30 rad/s at damping ratio 0.5, keep a point accelerated at a [m/s^2] about
    a / k behind its target: 1 cm at 9 m/s^2), ``rest_state`` on/off with ``rest_log_clamp`` and ``rest_deviatoric``. Time: ``interpolation``
    of the animation ("catmull_rom" or "linear"), ``cfl``, ``max_strain_per_step``. ``gravity`` [m/s^2].
    ``edge_length`` [m]: tet size for surface characters. ``volume``: keep nodal volumes with the Irving 2007
    projection (:mod:`fem.volume`; pair it with a low Poisson ratio). ``paint``: parameter name ->
    :class:`PaintSpec`.
    """

    youngs_modulus: float = 3e4
    poisson_ratio: float = 0.3
    density: float = 1000.0
    hardening_strain: float = 0.5
    hardening_factor: float = 4.0
    damping: float = 0.01
    target_stiffness: float = 900.0
    target_damping: float = 30.0
    rest_state: bool = True
    rest_log_clamp: float = math.log(2.0)
    rest_deviatoric: bool = False
    rest_weight: float = 1.0
    interpolation: str = "catmull_rom"
    cfl: float = 0.5
    max_strain_per_step: float = 0.1
    gravity: tuple = (0.0, 0.0, 0.0)
    edge_length: float | None = None
    volume: bool = False
    paint: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("target_stiffness", "target_damping", "damping"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SecondarySettings.{name}: expected a finite number >= 0, got {value!r}")
        if not 0.0 <= self.rest_weight <= 1.0:
            raise ValueError(f"SecondarySettings.rest_weight: expected a value in [0, 1], got {self.rest_weight!r}")
        unknown = sorted(set(self.paint) - set(PAINTABLE))
        if unknown:
            raise ValueError(f"SecondarySettings.paint: unknown parameter {unknown[0]!r} "
                             f"(paintable: {', '.join(PAINTABLE)})")
        if len(tuple(self.gravity)) != 3:
            raise ValueError(f"SecondarySettings.gravity: expected 3 numbers [m/s^2], got {self.gravity!r}")
        self.material()  # validates the material fields

    def material(self):
        from fem.materials import HardeningCorotated

        return HardeningCorotated(youngs_modulus=self.youngs_modulus, poisson_ratio=self.poisson_ratio,
                                  density=self.density, hardening_strain=self.hardening_strain,
                                  hardening_factor=self.hardening_factor)

    def to_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "paint"}
        out["gravity"] = list(self.gravity)
        out["paint"] = {name: {"surface_attribute": spec.surface_attribute,
                               "surface_values": spec.surface_values is not None,
                               "brushes": [dataclasses.asdict(b) for b in spec.brushes]}
                        for name, spec in self.paint.items()}
        return out


def painted_values(character: Character, settings: SecondarySettings) -> dict[str, np.ndarray]:
    """Every painted parameter: per tet for TET_PAINT names (tet_count,), per vertex for VERTEX_PAINT
    (vertex_count,). Unpainted parameters are absent (their setting is used as a constant)."""
    return paint_character(character, {name: getattr(settings, name) for name in settings.paint}, settings.paint)


def paint_character(character: Character, bases: dict, specs: dict) -> dict[str, np.ndarray]:
    """Paint ``specs`` (name -> :class:`PaintSpec`) over the base values ``bases`` (name -> number) on the
    character's rest tets; see :func:`painted_values`."""
    from fem.paint import paint_vertex_values, vertex_to_tet

    mesh = character.mesh
    out = {}
    for name, spec in specs.items():
        surface_values = spec.surface_values
        if spec.surface_attribute is not None:
            if spec.surface_attribute not in character.surface_data:
                raise ValueError(f"{character.source or character.name}: paint {name!r}: no vertex attribute "
                                 f"{spec.surface_attribute!r} (the file has "
                                 f"{sorted(character.surface_data) or 'none'})")
            surface_values = np.asarray(character.surface_data[spec.surface_attribute], dtype=np.float64)
        if surface_values is not None and np.shape(surface_values) != (character.surface_count,):
            raise ValueError(f"paint {name!r}: surface values must have shape ({character.surface_count},), "
                             f"got {np.shape(surface_values)}")
        values = paint_vertex_values(mesh.vertices, base=bases[name], extension=character.extension,
                                     surface_values=surface_values, brushes=spec.brushes)
        if name in TET_PAINT:
            values = vertex_to_tet(mesh.tets, values)
        if name in ("rest_weight",):
            bad = np.flatnonzero((values < 0.0) | (values > 1.0))
            if bad.size:
                raise ValueError(f"paint 'rest_weight': {bad.size} tet(s) outside [0, 1] (e.g. tet {bad[0]}: "
                                 f"{values[bad[0]]:.4g}); use brushes that keep it in range")
        elif name in VERTEX_PAINT + ("damping",) and (values < 0.0).any():
            raise ValueError(f"paint {name!r}: painted values must be >= 0, got a minimum of {values.min():.4g}")
        out[name] = values
    return out


def _deviation(simulated: np.ndarray, animated: np.ndarray) -> tuple[float, float]:
    distance = np.linalg.norm(simulated - animated, axis=1)
    return float(distance.max()), float(np.sqrt(np.mean(distance * distance)))


class SecondarySimulation:
    """One character's arena, built once, run over animations (material and paint fixed at construction).

    Taichi must be initialised (:func:`fem.backend.init`). Building compiles the kernels for this arena (about
    a second), so comparisons (rest state on/off, gains) reuse one simulation through :meth:`run`'s overrides.
    """

    def __init__(self, character: Character, settings: SecondarySettings | None = None):
        from fem.model import ModelBuilder
        from fem.solver import Solver

        self.character = character
        self.settings = settings = settings or SecondarySettings()
        started = time.perf_counter()
        self.paint = painted_values(character, settings)
        builder = ModelBuilder()
        builder.add_body(character.mesh, settings.material(), name=character.name, damping=settings.damping,
                         tet_parameters={k: v for k, v in self.paint.items()
                                         if k in MATERIAL_FIELDS + ("damping",)})
        self.model = builder.finalize()
        volume = None
        if settings.volume:
            from fem.volume import VolumeProjection

            volume = VolumeProjection(self.model)
        self.solver = Solver(self.model, gravity=tuple(settings.gravity), cfl=settings.cfl,
                             max_strain_per_step=settings.max_strain_per_step, volume=volume)
        self.build_seconds = time.perf_counter() - started

    def run(self, animation: Animation, *, on_frame=None, velocity_kick=None, rest_state: bool | None = None,
            target_stiffness: float | None = None, target_damping: float | None = None) -> dict:
        """Simulate over ``animation`` from its first pose (at the animation's velocity); returns the report.

        on_frame(index, surface_points (surface_count, 3), row: dict) is called for every output frame, frame
        0 included. velocity_kick: optional (frame, velocity [m/s], shape (3,) or (vertex_count, 3)) added to
        the tet vertices right after that frame (a blow). rest_state, target_stiffness, target_damping: override the settings (and the
        painted gains) for this run.
        """
        from .targeting import TargetTrack

        settings, character, paint = self.settings, self.character, self.paint
        started = time.perf_counter()
        track = TargetTrack(character, animation.frames, fps=animation.fps, loop=False,
                            interpolation=settings.interpolation,
                            rest_state=settings.rest_state if rest_state is None else rest_state,
                            log_clamp=settings.rest_log_clamp, deviatoric=settings.rest_deviatoric,
                            rest_weight=paint.get("rest_weight", settings.rest_weight))
        state, control = self.model.state(), self.model.control()
        state.set(positions=track.positions(0.0), velocities=track.velocities(0.0))
        control.set_targets(
            stiffness=paint.get("target_stiffness", settings.target_stiffness) if target_stiffness is None
            else target_stiffness,
            damping=paint.get("target_damping", settings.target_damping) if target_damping is None
            else target_damping)
        solver, mesh = self.solver, character.mesh
        period = 1.0 / animation.fps
        rows = []

        def record(frame: int, substeps: int) -> None:
            # Detail transfer: what the tets cannot show of the animated surface (zero when conforming) is
            # added back, so the deviation is the simulation's own.
            targets = track.positions(frame * period)
            detail = animation.frames[frame] - character.surface_positions(targets)
            surface = character.surface_positions(state.positions()) + detail
            max_dev, rms_dev = _deviation(surface, animation.frames[frame])
            row = {"frame": frame, "time": frame * period, "substeps": substeps, "max_deviation": max_dev,
                   "rms_deviation": rms_dev}
            rows.append(row)
            if on_frame is not None:
                on_frame(frame, surface, row)

        record(0, 0)
        prepare_seconds = time.perf_counter() - started
        sim_started = time.perf_counter()
        for frame in range(1, animation.frame_count):
            if velocity_kick is not None and velocity_kick[0] == frame - 1:
                kick = np.broadcast_to(np.asarray(velocity_kick[1], dtype=np.float64), (mesh.vertex_count, 3))
                state.set(velocities=state.velocities() + kick)
            t0 = (frame - 1) * period
            # Chosen from the state at the frame's start, so a re-sim takes the same substeps.
            stable = solver.stable_dt(state, control)
            if not stable * MAX_SUBSTEPS_PER_FRAME >= period:  # NaN too
                speed = float(np.sqrt((state.velocities() ** 2).sum(axis=1)).max())
                raise body_blowup(character.name, mesh, state.positions(), frame + 1,
                                  f"the stable substep {stable:.3g} s needs more than {MAX_SUBSTEPS_PER_FRAME} "
                                  f"substeps for the frame (vertex speeds up to {speed:.3g} m/s, or a material "
                                  "far too stiff for its density)")
            substeps = max(1, math.ceil(period / stable - 1e-9))
            dt = period / substeps
            for k in range(substeps):
                t_end = t0 + (k + 1) * dt
                control.set_targets(positions=track.positions(t_end), velocities=track.velocities(t_end))
                control.set_rest_stretch_inverse(track.rest_stretch_inverse(t0 + (k + 0.5) * dt))
                solver.step(state, state, control, dt)
            error = body_state_error(character.name, mesh, state.positions(), state.velocities(), frame=frame + 1)
            if error is not None:
                raise error
            record(frame, substeps)
        sim_seconds = time.perf_counter() - sim_started
        max_dev = np.array([r["max_deviation"] for r in rows])
        rms_dev = np.array([r["rms_deviation"] for r in rows])
        return {
            "character": character.name, "animation": animation.source, "tets": mesh.tet_count,
            "vertices": mesh.vertex_count, "surface_points": character.surface_count,
            "correspondence": "conforming" if character.conforming else "embedded",
            "frames": animation.frame_count, "fps": animation.fps, "size": character.size,
            "substeps": int(sum(r["substeps"] for r in rows)),
            "build_seconds": round(self.build_seconds + prepare_seconds, 3),
            "simulate_seconds": round(sim_seconds, 3),
            "seconds_per_frame": round(sim_seconds / max(animation.frame_count - 1, 1), 4),
            "max_deviation": float(max_dev.max()), "max_deviation_frame": int(max_dev.argmax()),
            "rms_deviation_mean": float(rms_dev.mean()), "final_max_deviation": float(max_dev[-1]),
            "inverted_animation_tets": int(track.inverted_tets),
            "per_frame": rows, "settings": settings.to_json(),
        }


def simulate_secondary(character: Character, animation: Animation, *, settings: SecondarySettings = None,
                       on_frame=None, velocity_kick=None) -> dict:
    """Build a :class:`SecondarySimulation` and run it once; returns the report."""
    return SecondarySimulation(character, settings).run(animation, on_frame=on_frame, velocity_kick=velocity_kick)


def run_secondary(character_path, animation_path, output, *, settings: SecondarySettings = None,
                  fps: float | None = None, overwrite: bool = False, obj: bool = False,
                  cache_dir=None) -> dict:
    """The ``crowd secondary`` command: read the files, simulate, write ``output``.

    Writes ``surface.h5`` (:mod:`crowd.surface_cache`, flushed every frame), ``report.json`` at the end and,
    with ``obj``, ``surface.####.obj`` per frame. Returns the report. A failure part-way leaves the frames
    written so far readable (``frames_done``) and no report.json.
    """
    from . import outputs
    from .surface_cache import SurfaceCacheWriter

    settings = settings or SecondarySettings()
    character = load_character(character_path, edge_length=settings.edge_length, cache_dir=cache_dir)
    animation = load_animation(animation_path, surface_count=character.surface_count, fps=fps,
                               tet_vertices=character.surface_vertices,
                               tet_vertex_count=character.mesh.vertex_count)
    folder = outputs.prepare_output_folder(output, overwrite=overwrite)
    attributes = {"character": str(character_path), "animation": str(animation_path),
                  "settings": json.dumps(settings.to_json())}
    with SurfaceCacheWriter(folder / "surface.h5", faces=character.surface_faces,
                            rest_points=character.rest_surface, fps=animation.fps,
                            frame_count=animation.frame_count, attributes=attributes) as cache:
        def on_frame(index, points, row):
            cache.write_frame(index, points, max_deviation=row["max_deviation"],
                              rms_deviation=row["rms_deviation"], substeps=row["substeps"])
            if obj:
                outputs.write_obj(outputs.frame_path(folder, "surface", index + 1, ".obj"), points,
                                  character.surface_faces)
            if index and index % 24 == 0:
                log.info("frame %d/%d: max deviation %.3g m", index + 1, animation.frame_count,
                         row["max_deviation"])

        report = simulate_secondary(character, animation, settings=settings, on_frame=on_frame)
    report["outputs"] = {"cache": "surface.h5", "report": "report.json",
                         "surfaces": f"surface_0001.obj .. surface_{animation.frame_count:04d}.obj" if obj else None}
    tmp = folder / ".report.json.tmp"
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(folder / "report.json")
    return report


def format_report(report: dict, folder) -> str:
    """The short human-readable report the CLI prints."""
    r = report
    size = r["size"]
    lines = [
        f"crowd secondary: {r['character']} ({r['correspondence']}, {r['tets']:,} tets) over {r['animation']}",
        f"  {r['frames']} frames at {r['fps']:g} fps in {r['substeps']:,} substeps: {r['simulate_seconds']:.1f} s "
        f"({r['seconds_per_frame']:.3f} s/frame, build {r['build_seconds']:.1f} s)",
        f"  deviation from the animation: max {r['max_deviation']:.4g} m ({100 * r['max_deviation'] / size:.2f}% "
        f"of the {size:.3g} m character) at frame {r['max_deviation_frame'] + 1}; mean RMS "
        f"{r['rms_deviation_mean']:.4g} m; last frame max {r['final_max_deviation']:.4g} m",
    ]
    if r["inverted_animation_tets"]:
        lines.append(f"  note: up to {r['inverted_animation_tets']} tets were inverted by the animation's pose "
                     f"(they keep their meshed rest shape)")
    lines.append("  frame   max dev [m]   rms dev [m]   substeps")
    rows = r["per_frame"]
    shown = rows if len(rows) <= 12 else rows[:6] + [None] + rows[-5:]
    for row in shown:
        lines.append("  ..." if row is None else f"  {row['frame'] + 1:5d}   {row['max_deviation']:11.4g}   "
                                                 f"{row['rms_deviation']:11.4g}   {row['substeps']:8d}")
    lines.append(f"  wrote surface.h5 and report.json to {folder}")
    return "\n".join(lines)
