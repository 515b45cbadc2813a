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

Modules: :mod:`~torchgpvi.logging.base` (the protocol, :class:`NullLogger`),
:mod:`~torchgpvi.logging.backends` (the buffered back-ends), :mod:`~torchgpvi.logging.readers`
(reading event files back), :mod:`~torchgpvi.logging.models` (the agent's models as scalars with
tags named after the env's coordinates); every public name is importable from ``torchgpvi.logging``.
"""

from torchgpvi.logging.backends import MemoryLogger, MultiLogger, TensorBoardLogger
from torchgpvi.logging.base import HParamValue, Logger, NullLogger, ScalarValue
from torchgpvi.logging.models import coordinate_names, log_models, model_tags
from torchgpvi.logging.readers import list_tags, read_hparams, read_scalars

__all__ = [
    "HParamValue",
    "Logger",
    "MemoryLogger",
    "MultiLogger",
    "NullLogger",
    "ScalarValue",
    "TensorBoardLogger",
    "coordinate_names",
    "log_models",
    "model_tags",
    "list_tags",
    "read_hparams",
    "read_scalars",
]
