"""What a rendered picture shows, pixel by pixel: the tests of playback, of several swimmers and of
the guide's screenshots look at real pixels with these."""
from __future__ import annotations

import numpy as np


def blueish(px) -> bool:
    """The single run's body colour (a mid blue), lit or in shade."""
    r, g, b = (int(c) for c in px[:3])
    return b > r + 40 and b > 90


def orangeish(px) -> bool:
    """The single run's path colour (orange)."""
    r, g, b = (int(c) for c in px[:3])
    return r > 150 and b < 110 and r > g


def patch(img: np.ndarray, column: int, row: int, half: int = 2) -> np.ndarray:
    """The pixels ``[n, 3]`` of the square of ``2 half + 1`` pixels a side around (column, row),
    cut at the picture's edges."""
    return img[max(row - half, 0):row + half + 1, max(column - half, 0):column + half + 1, :3].reshape(-1, 3)


def direction(rgb) -> np.ndarray:
    """``rgb`` scaled to unit length: its hue and saturation without its brightness, so that a
    colour lit or in shade compares with the colour it was drawn in."""
    v = np.asarray(rgb, dtype=np.float64)
    return v / max(np.linalg.norm(v), 1e-9)


def closest(rgb, colors) -> int:
    """The index of the colour of ``colors`` whose direction is nearest ``rgb``'s."""
    return int(np.argmax([direction(rgb) @ direction(c) for c in colors]))


def magentaish(px) -> bool:
    """The predicted trail's colour (magenta, drawn faint: pink on white)."""
    r, g, b = (int(c) for c in px[:3])
    return r > g + 40 and b > g + 40 and abs(r - b) < 50
