"""The logger protocol (:class:`Logger`) and the back-end that drops everything."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from types import TracebackType
from typing import Any

import numpy as np
import torch

__all__ = ["HParamValue", "Logger", "NullLogger", "ScalarValue"]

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
