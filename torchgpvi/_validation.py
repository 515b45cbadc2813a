"""Argument checks shared by the public API.

Every check raises :class:`~torchgpvi.errors.InputValidationError` (a ``ValueError``) whose
message starts with the argument's name, *before* any state is touched.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchgpvi.errors import InputValidationError

__all__ = [
    "as_tensor",
    "check_finite",
    "check_shape",
    "check_positive",
    "check_nonnegative",
    "check_in_range",
    "check_int",
]


def as_tensor(
    value: object,
    name: str,
    *,
    dtype: torch.dtype,
    device: torch.device | str,
    ndim: int | Sequence[int] | None = None,
    last_dim: int | None = None,
    finite: bool = True,
) -> torch.Tensor:
    """Convert ``value`` to a tensor of ``dtype`` on ``device`` and validate it.

    Args:
        value: array-like (numpy array, tensor, list, scalar).
        name: the argument's name, used in error messages.
        dtype: target floating dtype.
        device: target device.
        ndim: allowed number of dimensions (an int or a collection), or ``None`` for any.
        last_dim: required size of the last dimension, or ``None``.
        finite: reject NaN and inf.

    Returns:
        A tensor (a new one if a conversion happened; never a view that aliases ``value`` when
        ``value`` is a tensor of another dtype/device).

    Raises:
        InputValidationError: naming ``name``.
    """
    if isinstance(value, torch.Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise InputValidationError(f"{name}: expected a real tensor, got dtype {value.dtype}")
        t = value.detach().to(device=device, dtype=dtype)
    else:
        try:
            arr = np.asarray(value)
        except Exception as exc:  # pragma: no cover - numpy raises many types
            raise InputValidationError(f"{name}: cannot convert to an array ({exc})") from exc
        if arr.dtype == object or not (
            np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
        ):
            raise InputValidationError(
                f"{name}: expected real numbers, got an array of dtype {arr.dtype}"
            )
        if not arr.flags.writeable:  # torch cannot share read-only memory
            arr = arr.copy()
        t = torch.as_tensor(arr, dtype=dtype, device=device)
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
        if t.ndim not in allowed:
            raise InputValidationError(
                f"{name}: expected {' or '.join(map(str, allowed))} dimension(s), "
                f"got shape {tuple(t.shape)}"
            )
    if last_dim is not None and (t.ndim == 0 or t.shape[-1] != last_dim):
        raise InputValidationError(
            f"{name}: expected last dimension {last_dim}, got shape {tuple(t.shape)}"
        )
    if finite:
        check_finite(t, name)
    return t


def check_finite(t: torch.Tensor, name: str) -> None:
    """Raise if ``t`` holds NaN or inf (one reduction, one host sync)."""
    if t.numel() and not bool(torch.isfinite(t).all()):
        raise InputValidationError(f"{name}: contains NaN or inf")


def check_shape(t: torch.Tensor, shape: Sequence[int | None], name: str) -> None:
    """Raise unless ``t.shape`` matches ``shape`` (``None`` entries match any size)."""
    if t.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise InputValidationError(f"{name}: expected shape {want}, got {tuple(t.shape)}")


def _check_real(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputValidationError(f"{name}: expected a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputValidationError(f"{name}: must be finite, got {v}")
    return v


def check_positive(value: object, name: str) -> float:
    """Return ``float(value)`` if it is a finite number > 0, else raise."""
    v = _check_real(value, name)
    if v <= 0:
        raise InputValidationError(f"{name}: must be > 0, got {v}")
    return v


def check_nonnegative(value: object, name: str) -> float:
    """Return ``float(value)`` if it is a finite number >= 0, else raise."""
    v = _check_real(value, name)
    if v < 0:
        raise InputValidationError(f"{name}: must be >= 0, got {v}")
    return v


def check_in_range(
    value: object,
    name: str,
    low: float,
    high: float,
    *,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> float:
    """Return ``float(value)`` if it lies in the interval, else raise naming the interval."""
    v = _check_real(value, name)
    ok_low = v >= low if low_inclusive else v > low
    ok_high = v <= high if high_inclusive else v < high
    if not (ok_low and ok_high):
        lb = "[" if low_inclusive else "("
        hb = "]" if high_inclusive else ")"
        raise InputValidationError(f"{name}: must lie in {lb}{low}, {high}{hb}, got {v}")
    return v


def check_int(value: object, name: str, *, minimum: int | None = None) -> int:
    """Return ``int(value)`` if it is an integer (not bool) >= ``minimum``, else raise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputValidationError(f"{name}: expected an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise InputValidationError(f"{name}: must be >= {minimum}, got {v}")
    return v


def check_device(spec: object, name: str = "device") -> torch.device:
    """``spec`` as a :class:`torch.device` that exists on this machine.

    Raises:
        InputValidationError: naming ``name`` and saying what to do (not a device, a torch
            build without CUDA, no visible CUDA device, an index past the devices).
    """
    try:
        dev = torch.device(spec)  # type: ignore[arg-type]
    except (RuntimeError, TypeError, ValueError):
        raise InputValidationError(
            f"{name}: {spec}: not a torch device; use cpu, cuda or cuda:N"
        ) from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise InputValidationError(f"{name}: {spec}: torchgpvi runs on cpu or cuda; use cpu")
    if torch.version.cuda is None and getattr(torch.version, "hip", None) is None:
        raise InputValidationError(
            f"{name}: {spec}: this torch build ({torch.__version__}) has no CUDA; install a "
            "CUDA build (see the README: TORCH_SPEC) or use cpu"
        )
    if not torch.cuda.is_available():
        raise InputValidationError(
            f"{name}: {spec}: no CUDA device is visible (torch.cuda.is_available() is False); "
            "check the driver and CUDA_VISIBLE_DEVICES, or use cpu"
        )
    count = torch.cuda.device_count()
    if (dev.index or 0) >= count:
        raise InputValidationError(
            f"{name}: {spec}: only {count} CUDA device(s); use cuda:0..cuda:{count - 1}"
        )
    return dev
