"""A small logger protocol with TensorBoard, in-memory and null back-ends.

Modelled on Stable-Baselines3's logger: values are *recorded* under namespaced keys
(``charts/eval_error``, ``losses/mll``, ``time/step_ms``) and written together by
``dump(step)``. A scalar recorded several times before a dump is averaged. Tensor values are kept
as (detached, cloned) tensors and converted to Python floats only at dump time, in one transfer per
device, so recording never forces a host synchronisation.

Back-ends:

* :class:`NullLogger` drops everything (the default when no logging is wanted);
* :class:`TensorBoardLogger` writes TensorBoard event files with
  :class:`torch.utils.tensorboard.SummaryWriter` (flushed on every dump);
* :class:`MemoryLogger` keeps everything in Python lists (for tests and notebooks);
* :class:`MultiLogger` forwards to several loggers.

:func:`read_scalars`, :func:`read_hparams` and :func:`list_tags` read event files back (with
TensorBoard's ``EventAccumulator``), e.g. to check in tests which tags a run wrote.

matplotlib is optional: it is imported only when a figure is passed to :meth:`Logger.record_image`.
"""

from __future__ import annotations

import dataclasses
import io
import os
from abc import ABC, abstractmethod
from collections.abc import Mapping
from types import TracebackType
from typing import Any

import numpy as np
import torch

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError

__all__ = [
    "Logger",
    "MemoryLogger",
    "MultiLogger",
    "NullLogger",
    "TensorBoardLogger",
    "list_tags",
    "read_hparams",
    "read_scalars",
]

ScalarValue = float | int | np.number | torch.Tensor
"""A scalar: a Python or numpy number, or a one-element real tensor (any device)."""

HParamValue = bool | int | float | str
"""A hyperparameter value after normalisation (others are converted with ``str``)."""


class Logger(ABC):
    """The logger interface: ``record*`` values, then ``dump(step)`` writes them.

    Loggers are context managers; leaving the ``with`` block calls :meth:`close`.
    """

    @abstractmethod
    def record(self, key: str, value: ScalarValue) -> None:
        """Record a scalar under ``key``; values recorded again before a dump are averaged.

        Args:
            key: a tag such as ``"losses/mll"``.
            value: a number or a one-element real tensor (stored as is; converted at dump).

        Raises:
            InputValidationError: naming ``key`` or ``value``.
        """

    @abstractmethod
    def record_image(self, key: str, image: Any) -> None:
        """Record an image under ``key``; the last one recorded before a dump is written.

        Args:
            key: a tag such as ``"charts/value_function"``.
            image: an ``H x W x 3`` (or ``H x W x 4``, alpha dropped) ``uint8`` array, or a
                matplotlib ``Figure`` (rendered now, at its own dpi; the figure is not closed).

        Raises:
            InputValidationError: naming ``key`` or ``image``.
        """

    @abstractmethod
    def record_text(self, key: str, text: str) -> None:
        """Record a (markdown) text under ``key``; the last one before a dump is written."""

    @abstractmethod
    def record_hparams(
        self, hparams: Mapping[str, Any] | Any, metrics: Mapping[str, ScalarValue] | None = None
    ) -> None:
        """Record the run's hyperparameters (written at once) and summary metrics.

        Args:
            hparams: a mapping (nested mappings are flattened with ``.``) or a dataclass
                instance. Values other than ``bool``/``int``/``float``/``str`` are converted:
                numpy scalars and one-element tensors to numbers, anything else with ``str``.
            metrics: optional ``{tag: value}`` of metrics to show beside the hyperparameters;
                the values are recorded like :meth:`record` and written at the next dump.

        Raises:
            InputValidationError: naming ``hparams`` or ``metrics``.
        """

    @abstractmethod
    def dump(self, step: int) -> None:
        """Write everything recorded since the last dump at ``step`` (an int >= 0), then clear."""

    @abstractmethod
    def close(self) -> None:
        """Release the back-end (idempotent). Pending, undumped values are discarded."""

    def __enter__(self) -> Logger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class NullLogger(Logger):
    """A logger that does nothing (no validation, no storage)."""

    def record(self, key: str, value: ScalarValue) -> None:
        pass

    def record_image(self, key: str, image: Any) -> None:
        pass

    def record_text(self, key: str, text: str) -> None:
        pass

    def record_hparams(
        self, hparams: Mapping[str, Any] | Any, metrics: Mapping[str, ScalarValue] | None = None
    ) -> None:
        pass

    def dump(self, step: int) -> None:
        pass

    def close(self) -> None:
        pass


# -- value normalisation -------------------------------------------------------------------------


def _check_key(key: object, name: str = "key") -> str:
    if not isinstance(key, str) or not key:
        raise InputValidationError(f"{name}: expected a non-empty string, got {key!r}")
    return key


def _check_scalar(value: object, key: str) -> ScalarValue:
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


def _means(pending: Mapping[str, list[ScalarValue]]) -> dict[str, float]:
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


def _to_image(image: Any) -> np.ndarray:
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


def _flatten_hparams(hparams: Any) -> dict[str, HParamValue]:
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


def _check_metrics(metrics: Mapping[str, ScalarValue] | None) -> dict[str, ScalarValue]:
    if metrics is None:
        return {}
    if not isinstance(metrics, Mapping):
        raise InputValidationError(f"metrics: expected a mapping, got {type(metrics).__name__}")
    out = {}
    for k, v in metrics.items():
        _check_key(k, "metrics")
        try:
            out[k] = _check_scalar(v, k)
        except InputValidationError as exc:
            raise InputValidationError(f"metrics: {exc}") from exc
    return out


# -- buffered back-ends --------------------------------------------------------------------------


class _BufferedLogger(Logger):
    """Validates and buffers records; subclasses implement the ``_write*`` hooks."""

    def __init__(self) -> None:
        self._scalars: dict[str, list[ScalarValue]] = {}
        self._images: dict[str, np.ndarray] = {}
        self._texts: dict[str, str] = {}
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{type(self).__name__} is closed")

    def record(self, key: str, value: ScalarValue) -> None:
        self._check_open()
        self._scalars.setdefault(_check_key(key), []).append(_check_scalar(value, key))

    def record_image(self, key: str, image: Any) -> None:
        self._check_open()
        self._images[_check_key(key)] = _to_image(image)

    def record_text(self, key: str, text: str) -> None:
        self._check_open()
        if not isinstance(text, str):
            raise InputValidationError(f"text: expected a string, got {type(text).__name__}")
        self._texts[_check_key(key)] = text

    def record_hparams(
        self, hparams: Mapping[str, Any] | Any, metrics: Mapping[str, ScalarValue] | None = None
    ) -> None:
        self._check_open()
        flat = _flatten_hparams(hparams)
        checked = _check_metrics(metrics)
        self._write_hparams(flat, checked)
        for k, v in checked.items():
            self._scalars.setdefault(k, []).append(v)

    def dump(self, step: int) -> None:
        self._check_open()
        step = check_int(step, "step", minimum=0)
        scalars = _means(self._scalars)
        images, texts = self._images, self._texts
        self._scalars, self._images, self._texts = {}, {}, {}
        self._write(step, scalars, images, texts)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._scalars, self._images, self._texts = {}, {}, {}
            self._close()

    @abstractmethod
    def _write(
        self,
        step: int,
        scalars: dict[str, float],
        images: dict[str, np.ndarray],
        texts: dict[str, str],
    ) -> None: ...

    @abstractmethod
    def _write_hparams(
        self, hparams: dict[str, HParamValue], metrics: dict[str, ScalarValue]
    ) -> None: ...

    def _close(self) -> None:
        pass


class MemoryLogger(_BufferedLogger):
    """Keeps every dumped value in memory.

    Attributes:
        scalars: ``{tag: [(step, mean value), ...]}``.
        images: ``{tag: [(step, H x W x 3 uint8 array), ...]}``.
        texts: ``{tag: [(step, text), ...]}``.
        hparams: ``[(flat hyperparameters, {metric tag: value}), ...]``, one entry per
            :meth:`record_hparams` call (metric tensors converted to floats).
        steps: the step of every :meth:`dump`, in order.
    """

    def __init__(self) -> None:
        super().__init__()
        self.scalars: dict[str, list[tuple[int, float]]] = {}
        self.images: dict[str, list[tuple[int, np.ndarray]]] = {}
        self.texts: dict[str, list[tuple[int, str]]] = {}
        self.hparams: list[tuple[dict[str, HParamValue], dict[str, float]]] = []
        self.steps: list[int] = []

    def last(self, key: str) -> float:
        """The most recently dumped value of the scalar ``key`` (``KeyError`` if none)."""
        return self.scalars[key][-1][1]

    def _write(
        self,
        step: int,
        scalars: dict[str, float],
        images: dict[str, np.ndarray],
        texts: dict[str, str],
    ) -> None:
        self.steps.append(step)
        for k, v in scalars.items():
            self.scalars.setdefault(k, []).append((step, v))
        for k, im in images.items():
            self.images.setdefault(k, []).append((step, im))
        for k, t in texts.items():
            self.texts.setdefault(k, []).append((step, t))

    def _write_hparams(
        self, hparams: dict[str, HParamValue], metrics: dict[str, ScalarValue]
    ) -> None:
        self.hparams.append((dict(hparams), _means({k: [v] for k, v in metrics.items()})))


class TensorBoardLogger(_BufferedLogger):
    """Writes TensorBoard event files into ``logdir``.

    Scalars go through ``SummaryWriter.add_scalar``, images through ``add_image`` (``HWC``),
    texts through ``add_text``. Hyperparameters are written into the *same* run (not into a
    timestamped sub-run as ``SummaryWriter.add_hparams`` does), both for the HParams dashboard
    and as a markdown table under the text tag ``hyperparameters`` (as CleanRL does). The writer is
    flushed on every :meth:`dump`.

    Args:
        logdir: the run folder (created if missing), e.g. ``runs/{env}__{exp}__{seed}__{time}``.
        flush_secs: how often the writer flushes on its own, in seconds.
        max_queue: events queued before a forced flush.

    Raises:
        InputValidationError: naming ``logdir``, ``flush_secs`` or ``max_queue``.
    """

    def __init__(
        self, logdir: str | os.PathLike[str], *, flush_secs: int = 120, max_queue: int = 10
    ) -> None:
        super().__init__()
        if not isinstance(logdir, (str, os.PathLike)) or not os.fspath(logdir):
            raise InputValidationError(f"logdir: expected a path, got {logdir!r}")
        flush_secs = check_int(flush_secs, "flush_secs", minimum=1)
        max_queue = check_int(max_queue, "max_queue", minimum=1)
        from torch.utils.tensorboard import SummaryWriter

        self.logdir = os.fspath(logdir)
        self.writer = SummaryWriter(log_dir=self.logdir, flush_secs=flush_secs, max_queue=max_queue)

    def _write(
        self,
        step: int,
        scalars: dict[str, float],
        images: dict[str, np.ndarray],
        texts: dict[str, str],
    ) -> None:
        for k, v in scalars.items():
            self.writer.add_scalar(k, v, step)
        for k, im in images.items():
            self.writer.add_image(k, im, step, dataformats="HWC")
        for k, t in texts.items():
            self.writer.add_text(k, t, step)
        self.writer.flush()

    def _write_hparams(
        self, hparams: dict[str, HParamValue], metrics: dict[str, ScalarValue]
    ) -> None:
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        experiment, start, end = hparams_summary(hparams, {k: 0.0 for k in metrics})
        file_writer = self.writer._get_file_writer()
        for summary in (experiment, start, end):
            file_writer.add_summary(summary)
        rows = "\n".join(f"|{k}|{_md_escape(str(v))}|" for k, v in hparams.items())
        self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}", 0)
        self.writer.flush()

    def _close(self) -> None:
        self.writer.close()


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


class MultiLogger(Logger):
    """Forwards every call to several loggers (e.g. TensorBoard and memory).

    Args:
        *loggers: the loggers, called in order.

    Raises:
        InputValidationError: naming ``loggers`` if one is not a :class:`Logger`.
    """

    def __init__(self, *loggers: Logger) -> None:
        for lg in loggers:
            if not isinstance(lg, Logger):
                raise InputValidationError(
                    f"loggers: expected Logger instances, got {type(lg).__name__}"
                )
        self.loggers: tuple[Logger, ...] = loggers

    def record(self, key: str, value: ScalarValue) -> None:
        for lg in self.loggers:
            lg.record(key, value)

    def record_image(self, key: str, image: Any) -> None:
        if self.loggers and not isinstance(image, np.ndarray):
            image = _to_image(image)  # render a figure once
        for lg in self.loggers:
            lg.record_image(key, image)

    def record_text(self, key: str, text: str) -> None:
        for lg in self.loggers:
            lg.record_text(key, text)

    def record_hparams(
        self, hparams: Mapping[str, Any] | Any, metrics: Mapping[str, ScalarValue] | None = None
    ) -> None:
        for lg in self.loggers:
            lg.record_hparams(hparams, metrics)

    def dump(self, step: int) -> None:
        for lg in self.loggers:
            lg.dump(step)

    def close(self) -> None:
        for lg in self.loggers:
            lg.close()


# -- reading event files back --------------------------------------------------------------------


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
