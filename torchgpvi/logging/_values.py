"""Validation and conversion of recorded values (scalars, images, hyperparameters)."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.logging.base import HParamValue, ScalarValue


def check_key(key: object, name: str = "key") -> str:
    if not isinstance(key, str) or not key:
        raise InputValidationError(f"{name}: expected a non-empty string, got {key!r}")
    return key


def check_scalar(value: object, key: str) -> ScalarValue:
    """Validate a scalar without a host sync; tensors are detached and cloned."""
    if isinstance(value, torch.Tensor):
        if value.numel() != 1 or value.dtype == torch.bool or value.is_complex():
            raise InputValidationError(
                f"value: for {key!r}, expected a one-element real tensor, got shape "
                f"{tuple(value.shape)} and dtype {value.dtype}"
            )
        return value.detach().reshape(()).clone()
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "iuf":
        return float(value.reshape(()))
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise InputValidationError(f"value: for {key!r}, expected a real number, got {value!r}")
    if isinstance(value, np.complexfloating):
        raise InputValidationError(f"value: for {key!r}, expected a real number, got {value!r}")
    return value


def means(pending: Mapping[str, list[ScalarValue]]) -> dict[str, float]:
    """Average each key's values; tensors are moved to the host in one batch per device/dtype."""
    groups: dict[tuple[torch.device, torch.dtype], list[tuple[str, torch.Tensor]]] = {}
    sums: dict[str, float] = {}
    for key, values in pending.items():
        sums[key] = 0.0
        for v in values:
            if isinstance(v, torch.Tensor):
                groups.setdefault((v.device, v.dtype), []).append((key, v))
            else:
                sums[key] += float(v)
    for items in groups.values():
        host = torch.stack([t for _, t in items]).cpu().tolist()
        for (key, _), x in zip(items, host, strict=True):
            sums[key] += float(x)
    return {key: sums[key] / len(values) for key, values in pending.items()}


def to_image(image: Any) -> np.ndarray:
    """An ``H x W x 3`` ``uint8`` copy of an array or a rendered matplotlib figure."""
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray):
        try:
            from matplotlib.figure import Figure
        except ImportError as exc:
            raise InputValidationError(
                f"image: expected a uint8 array (matplotlib, needed for figures, is not "
                f"installed), got {type(image).__name__}"
            ) from exc
        if not isinstance(image, Figure):
            raise InputValidationError(
                f"image: expected an H x W x 3 uint8 array or a matplotlib Figure, got "
                f"{type(image).__name__}"
            )
        import matplotlib.image

        buf = io.BytesIO()
        image.savefig(buf, format="png", dpi="figure")
        buf.seek(0)
        rgba = matplotlib.image.imread(buf, format="png")  # float32 in [0, 1]
        return np.round(rgba[..., :3] * 255.0).astype(np.uint8)
    if image.ndim != 3 or image.shape[-1] not in (3, 4) or image.dtype != np.uint8:
        raise InputValidationError(
            f"image: expected an H x W x 3 uint8 array, got shape {image.shape} and dtype "
            f"{image.dtype}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise InputValidationError(f"image: empty image of shape {image.shape}")
    return np.array(image[..., :3], copy=True)


def _hparam_value(value: Any) -> HParamValue:
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (np.bool_, np.number)):
        return value.item()
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        return value.item()
    return str(value)


def flatten_hparams(hparams: Any) -> dict[str, HParamValue]:
    if dataclasses.is_dataclass(hparams) and not isinstance(hparams, type):
        hparams = dataclasses.asdict(hparams)
    if not isinstance(hparams, Mapping):
        raise InputValidationError(
            f"hparams: expected a mapping or a dataclass instance, got {type(hparams).__name__}"
        )
    out: dict[str, HParamValue] = {}

    def walk(prefix: str, m: Mapping[Any, Any]) -> None:
        for k, v in m.items():
            if not isinstance(k, str) or not k:
                raise InputValidationError(f"hparams: keys must be non-empty strings, got {k!r}")
            name = f"{prefix}{k}"
            if isinstance(v, Mapping):
                walk(name + ".", v)
            else:
                out[name] = _hparam_value(v)

    walk("", hparams)
    return out


def check_metrics(metrics: Mapping[str, ScalarValue] | None) -> dict[str, ScalarValue]:
    if metrics is None:
        return {}
    if not isinstance(metrics, Mapping):
        raise InputValidationError(f"metrics: expected a mapping, got {type(metrics).__name__}")
    out = {}
    for k, v in metrics.items():
        check_key(k, "metrics")
        try:
            out[k] = check_scalar(v, k)
        except InputValidationError as exc:
            raise InputValidationError(f"metrics: {exc}") from exc
    return out
