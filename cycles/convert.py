"""Conversions applied when a cycle is loaded: up axis, units, and the repair of inside-out surfaces.

A z-up input is turned into this project's y-up convention by the proper rotation (x, y, z) -> (x, z, -y)
(a quarter turn about +x: the old +z becomes +y, the old +y becomes -z), so handedness and face orientation are
kept. Scaling converts file units to metres. A yaw channel about the file's up axis is a yaw about +y after the
rotation, with the same angle, so only positions change.
"""

from __future__ import annotations

import warnings

import numpy as np

from .cycle import Cycle
from .surface import flipped_faces, is_inside_out, signed_volume

UP_AXES = ("y", "z")

#: Rotation taking z-up coordinates to y-up ones: y_up = Z_UP_TO_Y_UP @ z_up.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0],
                         [0.0, 0.0, 1.0],
                         [0.0, -1.0, 0.0]])


def check_conversion(*, up_axis: str, scale: float) -> float:
    """Validate the conversion options; returns scale as a float. Raises ValueError naming the option."""
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise ValueError(f"scale must be a number (metres per file unit), got {scale!r}") from None
    if not (np.isfinite(scale) and scale > 0.0):
        raise ValueError(f"scale must be finite and > 0 (metres per file unit), got {scale!r}")
    return scale


def to_y_up(positions, *, up_axis: str) -> np.ndarray:
    """Positions [any unit], shape (..., 3), in the y-up convention; a y-up input is returned as is."""
    positions = np.asarray(positions)
    if up_axis == "y":
        return positions
    # Written as a component shuffle, not a matrix product, so the conversion is exact (no 0 * x terms).
    return np.stack([positions[..., 0], positions[..., 2], -positions[..., 1]], axis=-1)


def convert_cycle(cycle: Cycle, *, up_axis: str = "y", scale: float = 1.0) -> Cycle:
    """The cycle rotated from up_axis ("y" or "z") to y-up and scaled by scale (metres per file unit, > 0).

    Rest vertices and the locomotion translation are converted in float64; frames are converted in float64 and
    stored as float32 again.
    """
    scale = check_conversion(up_axis=up_axis, scale=scale)
    if up_axis == "y" and scale == 1.0:
        return cycle
    changes = {
        "rest_vertices": to_y_up(cycle.rest_vertices, up_axis=up_axis) * scale,
        "frames": (to_y_up(cycle.frames.astype(np.float64), up_axis=up_axis) * scale).astype(np.float32),
    }
    if cycle.has_locomotion:
        changes["root_translation"] = to_y_up(cycle.root_translation, up_axis=up_axis) * scale
    return cycle.replace(**changes)


def orient_outward(cycle: Cycle, *, source: str) -> Cycle:
    """The cycle with its faces flipped when its rest surface is inside out (see
    :func:`cycles.surface.is_inside_out`), with a warning naming source (the file); otherwise the cycle itself.
    """
    if not is_inside_out(cycle.rest_vertices, cycle.faces):
        return cycle
    volume = signed_volume(cycle.rest_vertices, cycle.faces)
    warnings.warn(f"{source}: the rest surface is inside out (signed volume {volume:.6g} m^3); "
                  f"flipped the orientation of all {cycle.face_count} faces", stacklevel=3)
    return cycle.replace(faces=flipped_faces(cycle.faces))
