"""The buffered back-ends: :class:`MemoryLogger`, :class:`TensorBoardLogger`, and
:class:`MultiLogger` that forwards to several."""

from __future__ import annotations

import os
from abc import abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError
from torchgpvi.logging._values import (
    check_key,
    check_metrics,
    check_scalar,
    flatten_hparams,
    means,
    to_image,
)
from torchgpvi.logging.base import HParamValue, Logger, ScalarValue

__all__ = ["MemoryLogger", "MultiLogger", "TensorBoardLogger"]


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
        self._scalars.setdefault(check_key(key), []).append(check_scalar(value, key))

    def record_image(self, key: str, image: Any) -> None:
        self._check_open()
        self._images[check_key(key)] = to_image(image)

    def record_text(self, key: str, text: str) -> None:
        self._check_open()
        if not isinstance(text, str):
            raise InputValidationError(f"text: expected a string, got {type(text).__name__}")
        self._texts[check_key(key)] = text

    def record_hparams(
        self, hparams: Mapping[str, Any] | Any, metrics: Mapping[str, ScalarValue] | None = None
    ) -> None:
        self._check_open()
        flat = flatten_hparams(hparams)
        checked = check_metrics(metrics)
        self._write_hparams(flat, checked)
        for k, v in checked.items():
            self._scalars.setdefault(k, []).append(v)

    def dump(self, step: int) -> None:
        self._check_open()
        step = check_int(step, "step", minimum=0)
        scalars = means(self._scalars)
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
        self.hparams.append((dict(hparams), means({k: [v] for k, v in metrics.items()})))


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
            image = to_image(image)  # render a figure once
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
