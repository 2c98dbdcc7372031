"""A built-in 5 x 7 bitmap font (no font files) and burning text into RGB images, pure numpy.

Glyphs: digits, A-Z (lower case is drawn as upper case), space and ``. : / - _ ( ) = + #``.
"""

from __future__ import annotations

import numpy as np

GLYPH_WIDTH, GLYPH_HEIGHT = 5, 7

# Rows top to bottom, "1" = ink.
_GLYPHS = {
    "0": "01110 10001 10011 10101 11001 10001 01110", "1": "00100 01100 00100 00100 00100 00100 01110",
    "2": "01110 10001 00001 00010 00100 01000 11111", "3": "11111 00010 00100 00010 00001 10001 01110",
    "4": "00010 00110 01010 10010 11111 00010 00010", "5": "11111 10000 11110 00001 00001 10001 01110",
    "6": "00110 01000 10000 11110 10001 10001 01110", "7": "11111 00001 00010 00100 01000 01000 01000",
    "8": "01110 10001 10001 01110 10001 10001 01110", "9": "01110 10001 10001 01111 00001 00010 01100",
    "A": "01110 10001 10001 11111 10001 10001 10001", "B": "11110 10001 10001 11110 10001 10001 11110",
    "C": "01110 10001 10000 10000 10000 10001 01110", "D": "11100 10010 10001 10001 10001 10010 11100",
    "E": "11111 10000 10000 11110 10000 10000 11111", "F": "11111 10000 10000 11110 10000 10000 10000",
    "G": "01110 10001 10000 10111 10001 10001 01111", "H": "10001 10001 10001 11111 10001 10001 10001",
    "I": "01110 00100 00100 00100 00100 00100 01110", "J": "00111 00010 00010 00010 00010 10010 01100",
    "K": "10001 10010 10100 11000 10100 10010 10001", "L": "10000 10000 10000 10000 10000 10000 11111",
    "M": "10001 11011 10101 10101 10001 10001 10001", "N": "10001 10001 11001 10101 10011 10001 10001",
    "O": "01110 10001 10001 10001 10001 10001 01110", "P": "11110 10001 10001 11110 10000 10000 10000",
    "Q": "01110 10001 10001 10001 10101 10010 01101", "R": "11110 10001 10001 11110 10100 10010 10001",
    "S": "01111 10000 10000 01110 00001 00001 11110", "T": "11111 00100 00100 00100 00100 00100 00100",
    "U": "10001 10001 10001 10001 10001 10001 01110", "V": "10001 10001 10001 10001 10001 01010 00100",
    "W": "10001 10001 10001 10101 10101 10101 01010", "X": "10001 10001 01010 00100 01010 10001 10001",
    "Y": "10001 10001 10001 01010 00100 00100 00100", "Z": "11111 00001 00010 00100 01000 10000 11111",
    " ": "00000 00000 00000 00000 00000 00000 00000", ".": "00000 00000 00000 00000 00000 01100 01100",
    ":": "00000 01100 01100 00000 01100 01100 00000", "/": "00000 00001 00010 00100 01000 10000 00000",
    "-": "00000 00000 00000 11111 00000 00000 00000", "_": "00000 00000 00000 00000 00000 00000 11111",
    "(": "00010 00100 01000 01000 01000 00100 00010", ")": "01000 00100 00010 00010 00010 00100 01000",
    "=": "00000 00000 11111 00000 11111 00000 00000", "+": "00000 00100 00100 11111 00100 00100 00000",
    "#": "01010 01010 11111 01010 11111 01010 01010",
}

#: {character: bool mask (7, 5)}
GLYPHS = {c: np.array([[b == "1" for b in row] for row in rows.split()]) for c, rows in _GLYPHS.items()}


def text_mask(text: str, *, scale: int = 1, spacing: int = 1) -> np.ndarray:
    """Ink of ``text`` as a bool mask (7 * scale, (len * (5 + spacing) - spacing) * scale); raises ValueError
    for characters the font lacks."""
    text = text.upper()
    missing = sorted(set(text) - set(GLYPHS))
    if missing:
        raise ValueError(f"text {text!r}: the built-in font has no glyph for {''.join(missing)!r}")
    gap = np.zeros((GLYPH_HEIGHT, spacing), bool)
    parts = []
    for i, c in enumerate(text):
        parts += ([gap] if i else []) + [GLYPHS[c]]
    mask = np.concatenate(parts, axis=1) if parts else np.zeros((GLYPH_HEIGHT, 0), bool)
    return np.kron(mask, np.ones((scale, scale), bool)).astype(bool)


def burn_text(image: np.ndarray, text: str, *, x: int = 0, y: int = 0, scale: int = 2, padding: int = 1,
              ink=(255, 255, 255), box=(0, 0, 0)) -> tuple[int, int, int, int]:
    """Draw ``text`` into ``image`` (H, W, 3) uint8 in place: glyphs of ``scale`` pixels per font pixel on a
    box with ``padding`` font pixels around them, top-left corner at pixel (x, y). Returns the box (x0, y0,
    x1, y1), clipped to the image, exclusive ends."""
    mask = text_mask(text, scale=scale)
    pad = padding * scale
    h, w = mask.shape[0] + 2 * pad, mask.shape[1] + 2 * pad
    x1, y1 = min(x + w, image.shape[1]), min(y + h, image.shape[0])
    if x1 <= x or y1 <= y:
        return x, y, x, y
    region = image[y:y1, x:x1]
    region[...] = box
    ink_mask = np.zeros((h, w), bool)
    ink_mask[pad:pad + mask.shape[0], pad:pad + mask.shape[1]] = mask
    region[ink_mask[:y1 - y, :x1 - x]] = ink
    return x, y, x1, y1
