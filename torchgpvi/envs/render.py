"""Frames for ``render_mode="rgb_array"`` drawn with numpy alone (no pygame, no matplotlib).

Each function returns an ``H x W x 3`` ``uint8`` array; coordinates are in pixels with the origin
at the top left.
"""

from __future__ import annotations

import numpy as np

__all__ = ["blimp_frame", "canvas", "disc", "pendulum_frame", "segment"]

SIZE = 200
"""Side of the square frames (pixels)."""


def canvas(size: int = SIZE, color: tuple[int, int, int] = (255, 255, 255)) -> np.ndarray:
    """A ``size x size x 3`` frame filled with ``color``."""
    return np.full((size, size, 3), color, dtype=np.uint8)


def disc(img: np.ndarray, cx: float, cy: float, r: float, color: tuple[int, int, int]) -> None:
    """Fill the disc of radius ``r`` around ``(cx, cy)`` in place."""
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]]
    img[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = color


def segment(
    img: np.ndarray,
    p0: tuple[float, float],
    p1: tuple[float, float],
    width: float,
    color: tuple[int, int, int],
) -> None:
    """Fill the points within ``width / 2`` of the segment ``p0``-``p1`` in place."""
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]].astype(np.float64)
    (x0, y0), (x1, y1) = p0, p1
    dx, dy = x1 - x0, y1 - y0
    t = np.clip(((xx - x0) * dx + (yy - y0) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
    dist2 = (xx - x0 - t * dx) ** 2 + (yy - y0 - t * dy) ** 2
    img[dist2 <= (width / 2) ** 2] = color


def pendulum_frame(phi: float, size: int = SIZE) -> np.ndarray:
    """The pendulum at angle ``phi`` (rad, 0 upright, counter-clockwise positive)."""
    img = canvas(size)
    c = size / 2
    length = 0.4 * size
    tip = (c - length * np.sin(phi), c - length * np.cos(phi))
    disc(img, c, c - length, 3, (0, 160, 0))  # the goal: upright
    segment(img, (c, c), tip, 0.04 * size, (200, 60, 40))
    disc(img, tip[0], tip[1], 0.05 * size, (120, 30, 20))
    disc(img, c, c, 0.025 * size, (0, 0, 0))
    return img


def blimp_frame(height: float, goal: float, ceiling: float, size: int = SIZE) -> np.ndarray:
    """The blimp at ``height`` (m) between the floor (0) and ``ceiling``, the goal as a line."""
    img = canvas(size, (225, 238, 255))

    def row(h: float) -> float:
        return (1.0 - np.clip(h / ceiling, 0.0, 1.0)) * (size - 20) + 10

    segment(img, (0, row(goal)), (size - 1, row(goal)), 2, (0, 160, 0))
    segment(img, (0, row(0.0)), (size - 1, row(0.0)), 3, (90, 90, 90))
    y = row(height)
    yy, xx = np.mgrid[:size, :size]
    img[((xx - size / 2) / (0.22 * size)) ** 2 + ((yy - y) / (0.07 * size)) ** 2 <= 1.0] = (
        160,
        160,
        170,
    )
    return img
