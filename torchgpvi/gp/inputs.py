"""Validation of what a GP is given: query inputs, uncertain inputs, new targets, positions.

Each function returns the tensors in the layout the GP computes with, or raises
:class:`~torchgpvi.errors.InputValidationError` naming the argument. Finiteness checks of
queries follow :class:`torchgpvi.settings.validate_inputs`.
"""

from __future__ import annotations

import torch

from torchgpvi import _validation as V
from torchgpvi import settings
from torchgpvi.errors import InputValidationError

__all__ = ["as_indices", "as_queries", "as_targets", "as_uncertain"]


def as_queries(
    x: object, name: str, *, input_dim: int, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Size]:
    """``... x d`` queries -> ``(q x d, batch shape ...)``; no copy for a tensor of ``dtype``."""
    t = (
        x
        if isinstance(x, torch.Tensor) and x.dtype == dtype
        else V.as_tensor(x, name, dtype=dtype, device=device, finite=False)
    )
    if t.ndim == 0 or t.shape[-1] != input_dim:
        raise InputValidationError(
            f"{name}: expected last dimension {input_dim}, got shape {tuple(t.shape)}"
        )
    if t.device != device:
        raise InputValidationError(f"{name}: on device {t.device}, the GP is on {device}")
    if settings.validate_inputs.value():
        V.check_finite(t, name)
    return t.reshape(-1, input_dim), t.shape[:-1]


def as_uncertain(
    mu: object, var: object, *, input_dim: int, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
    """Gaussian inputs ``... x d`` means and (broadcasting) diagonal variances ->
    ``(q x d, q x d, batch shape ...)``."""
    m, batch = as_queries(mu, "mu", input_dim=input_dim, dtype=dtype, device=device)
    vt = (
        var
        if isinstance(var, torch.Tensor) and var.dtype == dtype
        else V.as_tensor(var, "var", dtype=dtype, device=device, finite=False)
    )
    try:
        vt = torch.broadcast_to(vt, (*batch, input_dim)).reshape(-1, input_dim)
    except RuntimeError as exc:
        raise InputValidationError(
            f"var: shape {tuple(vt.shape)} does not broadcast to mu's {(*batch, input_dim)}"
        ) from exc
    if settings.validate_inputs.value():
        V.check_finite(vt, "var")
        if bool((vt < 0).any()):
            raise InputValidationError("var: variances must be >= 0")
    return m, vt, batch


def as_targets(
    y: object, name: str, *, n: int, num_outputs: int, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """``n x k`` targets (for one output an ``n`` vector too) -> ``n x k``."""
    t = V.as_tensor(y, name, dtype=dtype, device=device, ndim=(1, 2))
    if num_outputs == 1 and t.ndim == 1:
        t = t.unsqueeze(-1)
    if t.ndim != 2 or t.shape != (n, num_outputs):
        raise InputValidationError(
            f"{name}: expected shape {(n, num_outputs)}, got {tuple(t.shape)}"
        )
    return t


def as_indices(indices: object, name: str, *, n: int) -> tuple[int, ...]:
    """Distinct positions in ``[0, n)`` (a sequence of ints or a 1-D integer tensor) -> sorted
    host integers (one host synchronisation for a device tensor)."""
    if isinstance(indices, torch.Tensor):
        if indices.ndim != 1 or indices.is_floating_point() or indices.is_complex():
            raise InputValidationError(
                f"{name}: expected a 1-D integer tensor, got {indices.dtype} of shape "
                f"{tuple(indices.shape)}"
            )
        values = indices.tolist()
    elif isinstance(indices, (list, tuple, range)):
        values = list(indices)
    else:
        raise InputValidationError(f"{name}: expected integer positions, got {indices!r}")
    if not all(isinstance(i, int) and not isinstance(i, bool) for i in values):
        raise InputValidationError(f"{name}: expected integer positions, got {values!r}")
    out = tuple(sorted(values))
    if len(set(out)) != len(out):
        raise InputValidationError(f"{name}: positions must be distinct, got {values!r}")
    if out and (out[0] < 0 or out[-1] >= n):
        raise InputValidationError(f"{name}: positions must lie in [0, {n}), got {values!r}")
    return out
