"""Cholesky factorisations with jitter escalation, their O(n^2) block extension, blocked maps."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from torchgpvi import settings
from torchgpvi.errors import NumericalError, NumericalWarning

__all__ = ["cholesky_with_jitter", "cholesky_append", "cho_solve", "chunked"]


def cholesky_with_jitter(A: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Lower Cholesky factor of a batch of symmetric matrices, escalating jitter on failure.

    Jitter is relative: ``j * mean(diag(A))`` is added to the diagonal, with ``j`` from
    :class:`torchgpvi.settings.jitter_escalation`. Each retry warns with
    :class:`~torchgpvi.errors.NumericalWarning`.

    Args:
        A: ``... x n x n`` symmetric matrices.

    Returns:
        ``(L, jitter)``: ``L`` is ``... x n x n``; ``jitter`` the absolute jitter used (0.0 if
        none was needed).

    Raises:
        NumericalError: if the matrix is not positive definite even with the largest jitter.
    """
    L, info = torch.linalg.cholesky_ex(A)
    if not bool((info > 0).any()):
        return L, 0.0
    initial, scale, max_tries = settings.jitter_escalation.value()
    diag_scale = float(A.detach().diagonal(dim1=-2, dim2=-1).abs().mean().clamp_min(1e-300))
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    j = initial
    for _ in range(max_tries):
        jitter = j * diag_scale
        L, info = torch.linalg.cholesky_ex(A + jitter * eye)
        if not bool((info > 0).any()):
            warnings.warn(
                f"kernel matrix not positive definite; added jitter {jitter:.3g} "
                f"({j:.1e} x mean diagonal)",
                NumericalWarning,
                stacklevel=3,
            )
            return L, jitter
        j *= scale
    raise NumericalError(
        f"Cholesky failed even with jitter {jitter:.3g}; the kernel matrix is not positive "
        "definite (check for duplicate inputs with zero noise, or NaN hyperparameters)"
    )


def cholesky_append(
    L: torch.Tensor, B: torch.Tensor, C: torch.Tensor
) -> tuple[torch.Tensor, float]:
    """Extend the factor of ``A`` to the factor of ``[[A, B], [B^T, C]]`` in ``O(n^2 m)``.

    Args:
        L: ``b x n x n`` lower factor of ``A``.
        B: ``b x n x m`` new cross-covariances.
        C: ``b x m x m`` covariance of the new points (noise included).

    Returns:
        ``(L_new, jitter)`` with ``L_new`` of shape ``b x (n + m) x (n + m)``; ``jitter`` is the
        jitter the new ``m x m`` block needed.
    """
    n = L.shape[-1]
    if n == 0:
        return cholesky_with_jitter(C)
    L21t = torch.linalg.solve_triangular(L, B, upper=False)  # b x n x m
    S = C - L21t.transpose(-1, -2) @ L21t
    L22, jitter = cholesky_with_jitter(S)
    top = torch.cat([L, torch.zeros_like(B)], dim=-1)
    bottom = torch.cat([L21t.transpose(-1, -2), L22], dim=-1)
    return torch.cat([top, bottom], dim=-2), jitter


def cho_solve(L: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
    """Solve ``(L L^T) X = Y``: ``b x n x n``, ``b x n x r`` -> ``b x n x r``."""
    return torch.cholesky_solve(Y, L, upper=False)


def chunked(
    fn: Callable[..., tuple[torch.Tensor, ...]], *tensors: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """Apply ``fn`` to row blocks of ``settings.query_chunk_size`` and concatenate.

    Many queries against many support points make ``q x n`` temporaries; in blocks they stay
    small enough for the allocator to reuse (one large temporary per operation is page-faulted in
    anew each time: measured 3x slower at 12,300 x 300).

    Args:
        fn: maps ``b x ...`` row blocks of every tensor to a tuple of ``b x ...`` results.
        tensors: ``q x ...`` each.

    Returns:
        ``fn``'s results for all ``q`` rows.
    """
    size = settings.query_chunk_size.value()
    q = tensors[0].shape[0]
    if q <= size:
        return fn(*tensors)
    parts = [fn(*(t[i : i + size] for t in tensors)) for i in range(0, q, size)]
    return tuple(torch.cat(cols, dim=0) for cols in zip(*parts))
