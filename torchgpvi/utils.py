"""Small helpers used across the package."""

from __future__ import annotations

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
    idx = torch.as_tensor(list(periodic), device=x.device, dtype=torch.long)
    mask = torch.zeros(x.shape[-1], dtype=torch.bool, device=x.device)
    mask[idx] = True
    return torch.where(mask, wrap_angle(x, period), x)
