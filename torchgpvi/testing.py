"""Shared helpers for torchgpvi's tests and for users testing code built on it (BoTorch-style).

* :data:`DTYPES` and :func:`devices` are what the suites are parametrized over: float32 and
  float64, the CPU and, where one is present, CUDA.
* :func:`tolerances` gives the ``rtol, atol`` a comparison at a dtype can expect.
* :func:`seeded` makes the seeded generator every test draws its numbers from.

Nothing here seeds global state; nothing is imported by the library itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["DTYPES", "Tolerance", "devices", "seeded", "tolerances"]

DTYPES: tuple[torch.dtype, ...] = (torch.float32, torch.float64)
"""The floating dtypes every GP, moment, reward and agent test runs in."""


def devices() -> list[str]:
    """``["cpu"]``, plus ``"cuda"`` when a CUDA device is available."""
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@dataclass(frozen=True)
class Tolerance:
    """Relative and absolute tolerances for ``torch.testing.assert_close``-style checks."""

    rtol: float
    atol: float

    def as_kwargs(self) -> dict[str, float]:
        return {"rtol": self.rtol, "atol": self.atol}


def tolerances(dtype: torch.dtype, *, loose: bool = False) -> Tolerance:
    """Tolerances for results computed in ``dtype``.

    Args:
        dtype: ``torch.float32`` or ``torch.float64``.
        loose: for results behind a Cholesky solve or a long reduction (float32 loses about
            ``cond(K) * 6e-8`` there).
    """
    if dtype == torch.float64:
        return Tolerance(1e-8, 1e-10) if not loose else Tolerance(1e-6, 1e-8)
    if dtype == torch.float32:
        return Tolerance(1e-4, 1e-5) if not loose else Tolerance(2e-3, 1e-3)
    raise ValueError(f"dtype: expected float32 or float64, got {dtype}")


def seeded(seed: int = 1234, device: str | torch.device = "cpu") -> torch.Generator:
    """A generator on ``device`` seeded with ``seed``."""
    return torch.Generator(device=device).manual_seed(seed)
