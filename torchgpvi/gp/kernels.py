"""Kernels GPyTorch lacks: an SE kernel made periodic in some coordinates (a wrapped Gaussian).

In a periodic coordinate ``p`` with period ``P`` the SE factor is replaced by its periodic
summation over the *wrapped* difference ``delta = wrap(x_p - x'_p)`` in ``[-P/2, P/2)``:

    k_p(delta) = sum_{m=-M..M} exp(-(delta + m P)^2 / (2 ell_p^2)).

The infinite sum is periodic and positive definite (a periodisation of a positive definite
function); truncated at ``M`` images the omitted terms weigh less than
``2 exp(-((2M + 1) P / 2)^2 / (2 ell_p^2))``, i.e. ``3e-8`` at ``M = 1``, ``ell_p = P / 4``,
so the kernel is periodic and positive definite to round-off; the periodic lengthscales are capped
at ``P / 4``. Because it is a *sum of SE kernels*, every moment-matching formula stays exact
(:mod:`torchgpvi.gp.moments`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from gpytorch.kernels import Kernel

__all__ = ["PeriodicImagesKernel"]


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
        n_images: int = 1,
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

    def forward(
        self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params: object
    ) -> torch.Tensor:
        """``... x n1 x d``, ``... x n2 x d`` -> ``... x n1 x n2`` (or ``... x n1`` if diag)."""
        ell = self.base_kernel.lengthscale  # ... x 1 x d
        if diag:
            diff = x1 - x2
        else:
            diff = x1.unsqueeze(-2) - x2.unsqueeze(-3)  # ... x n1 x n2 x d
            ell = ell.unsqueeze(-2)
        z = diff / ell
        d = x1.shape[-1]
        keep = [j for j in range(d) if j not in self.periodic]
        log_k = -0.5 * z[..., keep].square().sum(-1)
        out = torch.exp(log_k)
        P = self.period
        for p in self.periodic:
            delta = diff[..., p]
            delta = delta - P * torch.floor(delta / P + 0.5)
            lp = ell[..., p]
            acc = torch.exp(-0.5 * (delta / lp).square())
            for m in range(1, self.n_images + 1):
                acc = acc + torch.exp(-0.5 * ((delta + m * P) / lp).square())
                acc = acc + torch.exp(-0.5 * ((delta - m * P) / lp).square())
            out = out * acc
        return out
