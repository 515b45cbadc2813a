"""Reading TensorBoard event files back (tests, notebooks): scalars, tags, hyperparameters."""

from __future__ import annotations

import os
from typing import Any

from torchgpvi.errors import InputValidationError
from torchgpvi.logging.base import HParamValue

__all__ = ["list_tags", "read_hparams", "read_scalars"]


def _accumulator(logdir: str | os.PathLike[str]) -> Any:
    if not isinstance(logdir, (str, os.PathLike)) or not os.path.isdir(logdir):
        raise InputValidationError(f"logdir: not a directory: {logdir!r}")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(
        os.fspath(logdir), size_guidance={"scalars": 0, "images": 0, "tensors": 0}
    )
    acc.Reload()
    return acc


def read_scalars(logdir: str | os.PathLike[str]) -> dict[str, list[tuple[int, float]]]:
    """Read back every scalar of the event files directly in ``logdir`` (not sub-folders).

    Args:
        logdir: a run folder written by :class:`TensorBoardLogger`.

    Returns:
        ``{tag: [(step, value), ...]}`` in write order.

    Raises:
        InputValidationError: naming ``logdir`` if it is not a directory.
    """
    acc = _accumulator(logdir)
    return {
        tag: [(int(e.step), float(e.value)) for e in acc.Scalars(tag)]
        for tag in acc.Tags()["scalars"]
    }


def list_tags(logdir: str | os.PathLike[str]) -> dict[str, list[str]]:
    """The tags in the event files directly in ``logdir``.

    Args:
        logdir: a run folder written by :class:`TensorBoardLogger`.

    Returns:
        ``{"scalars": [...], "images": [...], "tensors": [...]}``; texts appear among the
        tensors as ``"{tag}/text_summary"`` (TensorBoard's naming).

    Raises:
        InputValidationError: naming ``logdir`` if it is not a directory.
    """
    tags = _accumulator(logdir).Tags()
    return {kind: sorted(tags.get(kind, [])) for kind in ("scalars", "images", "tensors")}


def read_hparams(logdir: str | os.PathLike[str]) -> dict[str, HParamValue]:
    """The hyperparameters last written into ``logdir`` by :meth:`Logger.record_hparams`.

    Args:
        logdir: a run folder written by :class:`TensorBoardLogger`.

    Returns:
        ``{name: value}`` (numbers come back as ``float``); empty if none were written.

    Raises:
        InputValidationError: naming ``logdir`` if it is not a directory.
    """
    from tensorboard.plugins.hparams import plugin_data_pb2

    try:
        content = _accumulator(logdir).PluginTagToContent("hparams")
    except KeyError:  # no hparams plugin data at all
        return {}
    raw = content.get("_hparams_/session_start_info")
    if raw is None:
        return {}
    info = plugin_data_pb2.HParamsPluginData.FromString(raw).session_start_info
    out: dict[str, HParamValue] = {}
    for name, value in info.hparams.items():
        kind = value.WhichOneof("kind")
        if kind == "number_value":
            out[name] = float(value.number_value)
        elif kind == "bool_value":
            out[name] = bool(value.bool_value)
        else:
            out[name] = str(value.string_value)
    return out
