"""Checks around a running shot: overlapping initial placements, a simulation that blows up, a full disk.

- :func:`overlap_error`: two characters whose placed surfaces interpenetrate at the first frame (deeper than
  :data:`OVERLAP_TOLERANCE`) are a scene mistake, refused by ``crowd validate`` and ``crowd run`` before
  anything is simulated or written.
- :func:`check_frame_state` (after every frame) and :func:`substep_blowup` (before every frame): a state that
  is not finite, moves faster than :data:`BLOWUP_SPEED`, spreads beyond :data:`BLOWUP_GROWTH` times its rest
  size, or needs more than :data:`MAX_SUBSTEPS_PER_FRAME` substeps stops the shot with
  :class:`SimulationBlowUp`, naming the character, the frame and its worst tets; the frames before it are
  already written.
- :func:`is_disk_full`: an ``OSError`` that means the disk (or quota) is full; :func:`run_failures` (while
  frames are written) and :func:`setup_failures` (before the first) turn it into a one-line user error.

The bounds are documented in ``docs/reliability.md``.
"""

from __future__ import annotations

import contextlib
import errno
from pathlib import Path

import numpy as np

#: [m] initial interpenetration of two characters' surfaces tolerated (surfaces touching, round-off).
OVERLAP_TOLERANCE = 0.01
#: [m/s] no vertex of a character shot moves this fast (a 100 m fall reaches 44 m/s; sound is 343 m/s).
BLOWUP_SPEED = 500.0
#: A character whose tet vertices span more than this many times its rest size (largest bounding-box side)
#: is exploding.
BLOWUP_GROWTH = 5.0
#: More substeps than this for one frame means the state (or a material far too stiff for its density) asks
#: for a time step that would take hours: stop rather than hang.
MAX_SUBSTEPS_PER_FRAME = 20000
#: Tets listed in a blow-up message.
WORST_TET_COUNT = 3

DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class SimulationBlowUp(RuntimeError):
    """The simulation diverged (``crowd`` exits with status 3). character: its name; frame: the shot frame
    that blew up; worst_tets: [(tet index within the character, volume ratio J)], worst first."""

    exit_status = 3

    def __init__(self, message: str, *, character: str, frame: int, worst_tets=()):
        super().__init__(message)
        self.character = character
        self.frame = frame
        self.worst_tets = list(worst_tets)


def is_disk_full(exc: BaseException) -> bool:
    """True for an OSError that says no space is left (ENOSPC, a quota, a file size limit); h5py's write
    errors carry the errno only in their text."""
    if not isinstance(exc, OSError):
        return False
    text = str(exc).lower()
    return exc.errno in DISK_FULL_ERRNOS or "no space left" in text or "quota exceeded" in text or \
        f"errno = {errno.ENOSPC}," in text


def overlap_error(path, names, penetrations) -> str | None:
    """The message for the deepest character-character penetration at the first frame, or None.

    penetrations: :class:`collision.preview.Penetration` list of the first frame (any kinds)."""
    between = [p for p in penetrations if p.kind == "character" and p.frame == 0]
    if not between:
        return None
    worst = max(between, key=lambda p: p.depth)
    pairs = len({tuple(sorted((p.first, p.second))) for p in between})
    return (f"{path}: characters {names[worst.first]!r} and {names[worst.second]!r} overlap at the first frame "
            f"({worst.vertex_count} surface vertices of {names[worst.first]!r} are inside {names[worst.second]!r}, "
            f"up to {worst.depth:.3g} m deep; {pairs} overlapping pair(s)); expected initial placements that do "
            f"not interpenetrate by more than {OVERLAP_TOLERANCE:g} m (move a character's position, or give the "
            f"layout more spacing / min_spacing / radius)")


def placement_overlap(path, instances, t: float) -> str | None:
    """:func:`overlap_error` of a built shot's characters placed by their layouts at shot time t [s]
    (where the simulation starts them), or None."""
    from collision.preview import kinematic_penetrations

    surfaces, faces = [], []
    for i in instances:
        q, _ = i.pose(t)
        placed, _ = i.placed_by_layout(q, np.zeros_like(q))
        surfaces.append(i.character.surface_positions(placed)[None])
        faces.append(i.character.surface_faces)
    found = kinematic_penetrations(surfaces, faces, tolerance=OVERLAP_TOLERANCE)
    return overlap_error(path, [i.config.name for i in instances], found)


def cache_holds(path, frame_start: int) -> str:
    """What an interrupted shot cache still holds, for messages: "out/shot.h5 holds frames 1..7 (readable,
    marked incomplete)"."""
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            done = int(f.attrs["frames_done"])
    except (OSError, KeyError) as exc:
        return f"{path} could not be read back ({exc})"
    if done == 0:
        return f"{path} holds no frame yet"
    return f"{path} holds frames {frame_start}..{frame_start + done - 1} (readable, marked incomplete)"


@contextlib.contextmanager
def run_failures(cache_path, folder, frame_start: int, progress: dict):
    """Around a shot's writing: a :class:`SimulationBlowUp` gets what the cache still holds appended; an
    ``OSError`` of a full disk becomes :class:`crowd.outputs.DiskFullError` naming the folder, what was being
    written (``progress["writing"]``), what the cache holds and how to resume."""
    from .outputs import DiskFullError

    try:
        yield
    except SimulationBlowUp as exc:
        exc.args = (f"{exc}; {cache_holds(cache_path, frame_start)}",)
        raise
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        (Path(folder) / ".summary.json.tmp").unlink(missing_ok=True)
        raise DiskFullError(f"{folder}: no space left on the device while writing {progress.get('writing')} "
                            f"({exc.strerror or exc}); {cache_holds(cache_path, frame_start)}; free space, then "
                            f"continue with: crowd run SCENE --resume -o {folder}") from exc


@contextlib.contextmanager
def setup_failures(folder, what: str):
    """Around the writes before a shot's first frame (``what``: scene.resolved.json, the new cache or take): an
    ``OSError`` of a full disk becomes :class:`crowd.outputs.DiskFullError` naming the folder and what was
    being written; nothing was simulated yet, so the fix is to free space and run the same command again."""
    from .outputs import DiskFullError

    try:
        yield
    except OSError as exc:
        if isinstance(exc, DiskFullError) or not is_disk_full(exc):
            raise
        raise DiskFullError(f"{folder}: no space left on the device while writing {what} ({exc.strerror or exc}), "
                            "before any frame was simulated; free space, then run the same command again") from exc


def volume_ratios(mesh, positions) -> np.ndarray:
    """J = det F = current / rest signed volume of every tet, shape (tet_count,); NaN where a corner is not
    finite."""
    from fem.mesh import tet_signed_volumes

    with np.errstate(all="ignore"):
        corners = positions[mesh.tets]
        finite = np.isfinite(corners).all(axis=(1, 2))
        safe = np.where(np.isfinite(positions), positions, 0.0)
        ratio = tet_signed_volumes(safe, mesh.tets) / mesh.rest_volumes
    return np.where(finite & np.isfinite(ratio), ratio, np.nan)


def worst_tets(mesh, positions, count: int = WORST_TET_COUNT) -> list[tuple[int, float]]:
    """The ``count`` worst tets as (index, J): non-finite first, then inverted (most negative J first), then
    the largest |log J|."""
    ratio = volume_ratios(mesh, positions)
    group = np.where(np.isnan(ratio), 0, np.where(ratio <= 0.0, 1, 2))
    with np.errstate(all="ignore"):
        secondary = np.where(group == 1, ratio, -np.abs(np.log(np.where(ratio > 0.0, ratio, 1.0))))
    order = np.lexsort((np.arange(len(ratio)), np.nan_to_num(secondary, nan=0.0), group))
    return [(int(i), float(ratio[i])) for i in order[:count]]


def body_blowup(name: str, mesh, x: np.ndarray, frame: int, reason: str) -> SimulationBlowUp:
    """The error for character ``name`` (tet mesh ``mesh``, tet positions x [m] (vertex_count, 3)) blowing up
    at frame ``frame`` for ``reason``, listing its worst tets."""
    tets = worst_tets(mesh, x)
    listed = ", ".join(f"{i}: J={j:.3g}" for i, j in tets)
    return SimulationBlowUp(
        f"{name}: the simulation blew up at frame {frame} ({reason}); worst tets (index: volume ratio J) "
        f"{listed}; the frames before frame {frame} are intact. Check the scene's units and lower the "
        f"stiffness, drive or targeting gains, or the cfl", character=name, frame=frame, worst_tets=tets)


def _blowup(instance, x, frame: int, reason: str) -> SimulationBlowUp:
    return body_blowup(instance.config.name, instance.character.mesh, x[instance.vertex_slice], frame, reason)


def body_state_error(name: str, mesh, x: np.ndarray, v: np.ndarray, *, frame: int) -> SimulationBlowUp | None:
    """The :class:`SimulationBlowUp` of one character whose tet positions x [m] and velocities v [m/s]
    (vertex_count, 3) after frame ``frame`` are not finite, faster than BLOWUP_SPEED or spread beyond
    BLOWUP_GROWTH times its rest size (``mesh.bounds``), else None."""
    if not (np.isfinite(x).all() and np.isfinite(v).all()):
        bad = int((~np.isfinite(x).all(axis=1) | ~np.isfinite(v).all(axis=1)).sum())
        return body_blowup(name, mesh, x, frame, f"{bad} vertices with non-finite positions or velocities")
    speed = float(np.sqrt((v * v).sum(axis=1)).max())
    if speed > BLOWUP_SPEED:
        return body_blowup(name, mesh, x, frame, f"a vertex moves at {speed:.3g} m/s, above {BLOWUP_SPEED:g} m/s")
    low, high = mesh.bounds
    rest = float((high - low).max())
    spread = float(np.ptp(x, axis=0).max())
    if spread > BLOWUP_GROWTH * rest:
        return body_blowup(name, mesh, x, frame, f"it spans {spread:.3g} m, more than {BLOWUP_GROWTH:g} times its "
                                                 f"rest size {rest:.3g} m")
    return None


def check_frame_state(instances, x: np.ndarray, v: np.ndarray, *, frame: int) -> None:
    """Raise :class:`SimulationBlowUp` for the first character whose tet positions x [m] or velocities v
    [m/s] (arena, (vertex_count, 3)) fail :func:`body_state_error` after shot frame ``frame``."""
    for i in instances:
        error = body_state_error(i.config.name, i.character.mesh, x[i.vertex_slice], v[i.vertex_slice],
                                 frame=frame)
        if error is not None:
            raise error


def substep_culprit(instances, v: np.ndarray, cfl_limits, period: float) -> tuple[int, float]:
    """(index into ``instances`` of the character to blame for too many substeps, its blame score): the one
    with the smallest CFL limit [s] (``cfl_limits`` per instance: cfl times its tets' smallest limit) when that
    limit alone needs more than MAX_SUBSTEPS_PER_FRAME substeps per frame of ``period`` [s] (a material far
    too stiff for its density), else the fastest. Scores compare across arenas (MPI ranks): higher is worse."""
    limits = np.asarray(cfl_limits, dtype=np.float64)
    stiff = limits * MAX_SUBSTEPS_PER_FRAME < period
    if stiff.any():
        k = int(np.argmin(np.where(stiff, limits, np.inf)))
        return k, 1e300 / max(float(limits[k]), 1e-300)  # any stiff character outranks every fast one
    speeds = np.array([float(np.sqrt((v[i.vertex_slice] ** 2).sum(axis=1)).max()) for i in instances])
    speeds = np.nan_to_num(speeds, nan=np.inf)
    k = int(np.argmax(speeds))
    return k, float(min(speeds[k], 1e299))


def substep_blowup(instances, x: np.ndarray, v: np.ndarray, *, frame: int, period: float, dt: float,
                   cfl_limits=None) -> SimulationBlowUp:
    """The error for a stable substep dt [s] at shot frame ``frame`` (of ``period`` [s]) that is not finite
    or needs more than MAX_SUBSTEPS_PER_FRAME substeps (call it when ``not dt * MAX_SUBSTEPS_PER_FRAME >=
    period``); names the character :func:`substep_culprit` blames (the fastest when ``cfl_limits`` is None)."""
    limits = np.full(len(instances), np.inf) if cfl_limits is None else cfl_limits
    culprit = instances[substep_culprit(instances, v, limits, period)[0]]
    speeds = [float(np.sqrt((v[i.vertex_slice] ** 2).sum(axis=1)).max()) for i in instances]
    count = f"{period / dt:.3g}" if dt > 0.0 and np.isfinite(dt) else "unbounded"
    return _blowup(culprit, x, frame, f"the stable substep {dt:.3g} s needs {count} substeps for the frame, more "
                                      f"than {MAX_SUBSTEPS_PER_FRAME} (vertex speeds up to {np.nanmax(speeds):.3g} "
                                      f"m/s, or a material far too stiff for its density)")
