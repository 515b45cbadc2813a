"""Kernels GPyTorch lacks: an SE kernel made periodic in some coordinates by summing images.

``k(x, x') = sum_{m=-M..M} k_SE(x + m P e, x')`` where ``e`` selects the periodic coordinates
and ``P`` is the period (``2 pi`` for angles). For inputs wrapped into one period and
lengthscales up to about ``P / 2`` the omitted images weigh less than
``exp(-((2M + 1) P / 2)^2 / (2 ell^2))`` (``< 1e-11`` for ``M = 2``, ``ell = pi``), so the kernel is
periodic and positive definite to that accuracy; constrain the periodic lengthscales accordingly.
Because it is a *sum of SE kernels*, every moment-matching formula stays exact: an uncertain
input sees ``2M + 1`` shifted copies of the support set (see :mod:`torchgpvi.gp.moments`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from gpytorch.kernels import Kernel

__all__ = ["PeriodicImagesKernel", "image_shifts"]


def image_shifts(
    dim: int,
    periodic: Sequence[int],
    period: float = 2 * math.pi,
    n_images: int = 2,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """All image offsets: ``K x dim`` with ``K = (2 n_images + 1) ** len(periodic)``.

    The zero shift comes first.
    """
    ms = sorted(range(-n_images, n_images + 1), key=abs)
    rows = []
    for combo in itertools.product(ms, repeat=len(periodic)):
        row = [0.0] * dim
        for p, m in zip(periodic, combo):
            row[p] = m * period
        rows.append(row)
    if not rows:
        rows = [[0.0] * dim]
    return torch.tensor(rows, dtype=dtype, device=device)


class PeriodicImagesKernel(Kernel):
    """Sum of a base kernel over shifted images of the first argument.

    Args:
        base_kernel: a stationary kernel (an ``RBFKernel`` here) that owns the lengthscales.
        periodic: indices of the periodic input coordinates.
        period: the period (same for every periodic coordinate).
        n_images: ``M``; ``2M + 1`` images per periodic coordinate.
    """

    is_stationary = True

    def __init__(
        self,
        base_kernel: Kernel,
        periodic: Sequence[int],
        period: float = 2 * math.pi,
        n_images: int = 2,
        **kwargs: object,
    ) -> None:
        super().__init__(**kwargs)
        self.base_kernel = base_kernel
        self.periodic = tuple(int(p) for p in periodic)
        self.period = float(period)
        self.n_images = int(n_images)

    @property
    def lengthscale(self) -> torch.Tensor:  # type: ignore[override]
        return self.base_kernel.lengthscale

    def shifts(self, dim: int, like: torch.Tensor) -> torch.Tensor:
        """``K x dim`` image offsets on ``like``'s dtype and device."""
        return image_shifts(
            dim, self.periodic, self.period, self.n_images, dtype=like.dtype, device=like.device
        )

    def forward(
        self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params: object
    ) -> torch.Tensor:
        """``... x n1 x d``, ``... x n2 x d`` -> ``... x n1 x n2`` (or ``... x n1`` if diag)."""
        shifts = self.shifts(x1.shape[-1], x1)
        out = None
        for s in shifts:
            k = self.base_kernel.forward(x1 + s, x2, diag=diag, **params)
            out = k if out is None else out + k
        return out
