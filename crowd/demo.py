"""The built-in demo shot: a soft jelly figure dropped onto the ground, squashed, recovering.

It exercises the whole path that exists today: a tet mesh of a character-like body, the spline-hardening
flesh, implicit Green-strain-rate damping, the Newmark step with CFL substeps, ground contact with Coulomb
friction, per-frame surface output (an OBJ sequence DCCs read) and a summary. The crowd shot replaces it
once cycle libraries and the rigid layer exist.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import outputs

log = logging.getLogger("crowd.demo")

# The figure, a squat jelly creature in metres, y up, standing on a flat base at y = 0 (the lattice starts
# there): the primitives whose union it is.
FIGURE = (
    ("ellipsoid", (0.0, 0.36, 0.0), (0.32, 0.42, 0.26)),  # body
    ("sphere", (0.0, 0.90, 0.0), 0.19),  # head
    ("capsule", (-0.27, 0.56, 0.0), (-0.42, 0.36, 0.05), 0.065),  # arms
    ("capsule", (0.27, 0.56, 0.0), (0.42, 0.36, 0.05), 0.065),
    ("ellipsoid", (-0.14, 0.05, 0.04), (0.11, 0.08, 0.15)),  # feet
    ("ellipsoid", (0.14, 0.05, 0.04), (0.11, 0.08, 0.15)),
)


def figure_inside(points: np.ndarray) -> np.ndarray:
    """True where points (N, 3) [m] lie inside the demo figure."""
    inside = np.zeros(len(points), dtype=bool)
    for kind, *params in FIGURE:
        if kind == "sphere":
            centre, radius = np.asarray(params[0]), params[1]
            inside |= np.linalg.norm(points - centre, axis=1) < radius
        elif kind == "ellipsoid":
            centre, radii = np.asarray(params[0]), np.asarray(params[1])
            inside |= (((points - centre) / radii) ** 2).sum(axis=1) < 1.0
        else:
            a, b, radius = np.asarray(params[0]), np.asarray(params[1]), params[2]
            ab = b - a
            t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
            inside |= np.linalg.norm(points - (a + t[:, None] * ab), axis=1) < radius
    return inside


@dataclass(frozen=True)
class DemoSettings:
    """Settings of the demo shot (SI units)."""

    frames: int = 36
    fps: float = 24.0
    spacing: float = 0.08  # lattice spacing of the figure's tet mesh [m]
    drop_height: float = 0.25  # height of the feet above the ground at t = 0 [m]
    drop_speed: float = 2.0  # downward speed at t = 0 [m/s]
    # Stiff enough to stand: a jelly column of radius r buckles under its own weight above
    # (7.84 E r^2 / (4 rho g))^(1/3), about 1 m at E = 5e4 Pa for this body.
    youngs_modulus: float = 2e5  # [Pa]
    poisson_ratio: float = 0.3
    density: float = 1000.0  # [kg/m^3]
    damping: float = 0.02  # Rayleigh coefficient k_R [s]
    friction: float = 0.6


def run_demo(output: str | Path, *, settings: DemoSettings = DemoSettings(), overwrite: bool = False) -> dict:
    """Simulate the demo shot, write ``surface_####.obj`` frames and ``summary.json`` into ``output``.

    Returns the summary (also written as JSON). Taichi must already be initialised (:func:`fem.backend.init`).
    """
    from collision import ColliderPlane
    from fem.generators import implicit_tet_mesh
    from fem.materials import HardeningCorotated
    from fem.mesh_io import write_tet_mesh
    from fem.model import ModelBuilder
    from fem.solver import Solver

    folder = outputs.prepare_output_folder(output, overwrite=overwrite)
    started = time.perf_counter()
    mesh = implicit_tet_mesh(figure_inside, (-0.5, 0.0, -0.3), (0.5, 1.1, 0.3), settings.spacing,
                             name="jelly_figure")
    material = HardeningCorotated(youngs_modulus=settings.youngs_modulus, poisson_ratio=settings.poisson_ratio,
                                  density=settings.density)
    lift = settings.drop_height - mesh.vertices[:, 1].min()
    builder = ModelBuilder()
    builder.add_body(mesh, material, name="jelly_figure", damping=settings.damping,
                     positions=mesh.vertices + np.array([0.0, lift, 0.0]))
    model = builder.finalize()
    solver = Solver(model)
    ground = ColliderPlane(friction=settings.friction)
    state, control = model.state(), model.control()
    state.set(velocities=np.tile([0.0, -settings.drop_speed, 0.0], (mesh.vertex_count, 1)))
    write_tet_mesh(folder / "rest_tets.vtu", mesh)

    faces = mesh.boundary_faces
    surface_vertices, surface_faces = np.unique(faces, return_inverse=True)
    surface_faces = surface_faces.reshape(faces.shape)
    rest_height = float(np.ptp(mesh.vertices[:, 1]))
    stats = {"min_height_ratio": 1.0, "min_height_time": 0.0, "min_volume_ratio": 1.0, "inverted_max": 0,
             "lowest_y": np.inf, "substeps": 0}
    build_seconds = time.perf_counter() - started
    sim_started = time.perf_counter()
    for frame in range(1, settings.frames + 1):
        if frame > 1:
            stats["substeps"] += solver.advance(state, control, 1.0 / settings.fps, colliders=[ground])
        x = state.positions()
        outputs.write_obj(outputs.frame_path(folder, "surface", frame, ".obj"), x[surface_vertices],
                          surface_faces)
        _update_stats(stats, mesh, x, rest_height, (frame - 1) / settings.fps)
        if frame % 24 == 0 or frame == settings.frames:
            log.info("frame %d/%d, %d substeps so far, %.2f s/frame", frame, settings.frames, stats["substeps"],
                     (time.perf_counter() - sim_started) / max(frame - 1, 1))
    sim_seconds = time.perf_counter() - sim_started
    x = state.positions()
    F = mesh.deformation_gradients(x)
    summary = {
        "body": mesh.name, "tets": mesh.tet_count, "vertices": mesh.vertex_count,
        "material": type(material).__name__, "settings": asdict(settings),
        "frames": settings.frames, "substeps": stats["substeps"],
        "build_seconds": round(build_seconds, 3), "simulate_seconds": round(sim_seconds, 3),
        "seconds_per_frame": round(sim_seconds / max(settings.frames - 1, 1), 4),
        "min_height_ratio": round(stats["min_height_ratio"], 4),
        "min_height_time": round(stats["min_height_time"], 4),
        "min_volume_ratio": round(stats["min_volume_ratio"], 4),
        "max_inverted_tets": stats["inverted_max"],
        "lowest_vertex_y": float(stats["lowest_y"]),
        "final_height_ratio": round(float(np.ptp(x[:, 1])) / rest_height, 4),
        "final_max_strain": float(np.abs(np.transpose(F, (0, 2, 1)) @ F - np.eye(3)).max()),
        "outputs": {"surfaces": f"surface_0001.obj .. surface_{settings.frames:04d}.obj",
                    "rest_tets": "rest_tets.vtu"},
    }
    tmp = folder / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(folder / "summary.json")
    return summary


def _update_stats(stats: dict, mesh, x: np.ndarray, rest_height: float, t: float) -> None:
    det = np.linalg.det(mesh.deformation_gradients(x))
    height = float(np.ptp(x[:, 1])) / rest_height
    if height < stats["min_height_ratio"]:
        stats["min_height_ratio"], stats["min_height_time"] = height, t
    stats["min_volume_ratio"] = min(stats["min_volume_ratio"], float(det.min()))
    stats["inverted_max"] = max(stats["inverted_max"], int((det <= 0).sum()))
    stats["lowest_y"] = min(stats["lowest_y"], float(x[:, 1].min()))


def format_summary(summary: dict, folder: str | Path) -> str:
    """The human-readable summary the CLI prints."""
    s = summary
    return "\n".join([
        f"crowd demo: {s['body']} ({s['material']}), {s['tets']:,} tets, {s['vertices']:,} vertices",
        f"  simulated {s['frames']} frames ({(s['frames'] - 1) / s['settings']['fps']:.2f} s at "
        f"{s['settings']['fps']:g} fps) in {s['substeps']:,} substeps: {s['simulate_seconds']:.1f} s wall, "
        f"{s['seconds_per_frame']:.3f} s/frame (build {s['build_seconds']:.1f} s)",
        f"  impact: squashed to {100 * s['min_height_ratio']:.1f}% of its height at t = {s['min_height_time']:.2f} s;"
        f" smallest tet volume ratio {s['min_volume_ratio']:.3f}; inverted tets at worst {s['max_inverted_tets']}",
        f"  ground: lowest vertex y = {s['lowest_vertex_y']:.2e} m",
        f"  recovery: final height {100 * s['final_height_ratio']:.1f}% of rest, "
        f"max |F^T F - I| = {s['final_max_strain']:.3f}",
        f"  wrote {s['outputs']['surfaces']}, rest_tets.vtu and summary.json to {folder}",
    ])
