"""Small helpers used across the package."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import torch

__all__ = ["wrap_angle", "wrap_periodic"]


def wrap_angle(x: torch.Tensor, period: float = 2 * math.pi) -> torch.Tensor:
    """Wrap angles into ``[-period/2, period/2)``; any shape, differentiable almost everywhere."""
    half = period / 2
    return torch.remainder(x + half, period) - half


def wrap_periodic(
    x: torch.Tensor, periodic: Sequence[int], period: float = 2 * math.pi
) -> torch.Tensor:
    """Return a copy of ``x`` (``... x d``) with the coordinates ``periodic`` wrapped.

    Out-of-place, so it is safe inside autograd graphs.
    """
    if len(periodic) == 0:
        return x
    return torch.where(_mask(x.shape[-1], tuple(periodic), x.device), wrap_angle(x, period), x)


@functools.lru_cache(maxsize=64)
def _mask(d: int, periodic: tuple[int, ...], device: torch.device) -> torch.Tensor:
    """``d`` bool mask of the periodic coordinates, built once per device (no host-to-device
    copy per call)."""
    mask = torch.zeros(d, dtype=torch.bool)
    mask[list(periodic)] = True
    return mask.to(device)
