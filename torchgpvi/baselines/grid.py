"""A regular 2-D state grid with bilinear interpolation (periodic axes wrap): the DP's table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError

__all__ = ["StateGrid"]


@dataclass(frozen=True)
class StateGrid:
    """A regular grid over a 2-D box; periodic axes have no duplicated end point.

    Attributes:
        lows: lower bounds ``(l_1, l_2)``.
        highs: upper bounds ``(u_1, u_2)``; a periodic axis has period ``u_i - l_i``.
        shape: points per axis ``(n_1, n_2)``.
        periodic: which axes wrap around.
    """

    lows: tuple[float, float]
    highs: tuple[float, float]
    shape: tuple[int, int]
    periodic: tuple[bool, bool] = (False, False)

    def __post_init__(self) -> None:
        for i in range(2):
            check_int(self.shape[i], f"shape[{i}]", minimum=2)
            if not self.highs[i] > self.lows[i]:
                raise InputValidationError(f"highs[{i}]: must exceed lows[{i}]")

    @property
    def size(self) -> int:
        """Number of grid points ``n_1 * n_2``."""
        return self.shape[0] * self.shape[1]

    def spacing(self, axis: int) -> float:
        """Distance between neighbouring points along ``axis``."""
        n = self.shape[axis]
        span = self.highs[axis] - self.lows[axis]
        return span / n if self.periodic[axis] else span / (n - 1)

    def axis(self, axis: int) -> np.ndarray:
        """The ``n_axis`` coordinates along ``axis``."""
        return self.lows[axis] + self.spacing(axis) * np.arange(self.shape[axis])

    def points(self) -> np.ndarray:
        """All grid points, ``(n_1 n_2) x 2``, row-major (axis 1 fastest)."""
        x1, x2 = np.meshgrid(self.axis(0), self.axis(1), indexing="ij")
        return np.stack((x1.ravel(), x2.ravel()), axis=-1)

    def locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bilinear stencils of points ``x`` (``... x 2``).

        Off-grid coordinates on a non-periodic axis are clamped to the boundary (constant
        extrapolation); periodic axes wrap.

        Returns:
            ``(index, weight)``, both ``... x 4``: flat indices into a ``n_1 x n_2`` table
            (int64) and the interpolation weights (float64, summing to 1).
        """
        i0s, i1s, ws = [], [], []
        for ax in range(2):
            n = self.shape[ax]
            u = (x[..., ax] - self.lows[ax]) / self.spacing(ax)
            if self.periodic[ax]:
                f = np.floor(u)
                w = u - f
                i0 = np.remainder(f.astype(np.int64), n)
                i1 = np.remainder(i0 + 1, n)
            else:
                u = np.clip(u, 0.0, n - 1)
                i0 = np.minimum(np.floor(u).astype(np.int64), n - 2)
                w = u - i0
                i1 = i0 + 1
            i0s.append(i0)
            i1s.append(i1)
            ws.append(w)
        n2 = self.shape[1]
        index = np.stack(
            (
                i0s[0] * n2 + i0s[1],
                i0s[0] * n2 + i1s[1],
                i1s[0] * n2 + i0s[1],
                i1s[0] * n2 + i1s[1],
            ),
            axis=-1,
        )
        w1, w2 = ws
        weight = np.stack(((1 - w1) * (1 - w2), (1 - w1) * w2, w1 * (1 - w2), w1 * w2), axis=-1)
        return index, weight

    def interpolate(self, table: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of ``table`` (``n_1 x n_2``) at points ``x`` (``... x 2``).

        Returns:
            ``...`` interpolated values.
        """
        index, weight = self.locate(x)
        return np.einsum("...k,...k->...", table.reshape(-1)[index], weight)
