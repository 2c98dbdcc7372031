"""Colours of the preview: a fixed palette of distinct hues for characters, and neutral scene colours.

All colours are linear RGB in [0, 1]. Shading multiplies a colour by one factor, so a character's hue in
the image is its palette hue.
"""

from __future__ import annotations

import colorsys

import numpy as np

#: Hues [deg] of the first characters, ordered so that neighbours in the list are far apart.
PALETTE_HUES = (210.0, 28.0, 125.0, 350.0, 270.0, 55.0, 180.0, 310.0, 90.0, 240.0, 8.0, 150.0)
SATURATION, VALUE = 0.7, 0.92

GROUND = (0.78, 0.78, 0.76)
COLLIDER = (0.62, 0.6, 0.56)
SKY_TOP = (0.16, 0.18, 0.22)
SKY_BOTTOM = (0.42, 0.45, 0.5)


def character_hue(index: int) -> float:
    """Hue [deg] of character ``index``: the fixed palette, then golden-angle steps for bigger crowds."""
    if index < len(PALETTE_HUES):
        return PALETTE_HUES[index]
    return (PALETTE_HUES[-1] + 137.50776 * (index - len(PALETTE_HUES) + 1)) % 360.0


def character_colour(index: int) -> np.ndarray:
    """RGB in [0, 1], shape (3,), of character ``index``."""
    return np.array(colorsys.hsv_to_rgb(character_hue(index) / 360.0, SATURATION, VALUE))


def hue_of(rgb) -> np.ndarray:
    """Hue [deg] of RGB colours (..., 3) in any positive scale (nan where the colour is grey)."""
    rgb = np.asarray(rgb, np.float64)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    top, bottom = rgb.max(axis=-1), rgb.min(axis=-1)
    span = np.where(top > bottom, top - bottom, np.nan)
    h = np.where(top == r, (g - b) / span % 6.0, np.where(top == g, (b - r) / span + 2.0, (r - g) / span + 4.0))
    return 60.0 * h
