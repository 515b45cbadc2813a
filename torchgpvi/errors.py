"""Exceptions and warnings of torchgpvi (one base class, as in BoTorch)."""

from __future__ import annotations


class TorchGPVIError(Exception):
    """Base class of every error torchgpvi raises on purpose."""


class InputValidationError(TorchGPVIError, ValueError):
    """A public function got a bad argument (shape, dtype, NaN/inf, bounds).

    Subclasses :class:`ValueError` so that ``except ValueError`` keeps working.
    The message always names the argument.
    """


class NumericalError(TorchGPVIError, RuntimeError):
    """A numerical operation failed even after recovery (e.g. jitter escalation)."""


class DivergenceError(NumericalError):
    """The value function's targets grew without bound."""


class TrainerError(TorchGPVIError, RuntimeError):
    """The background hyperparameter trainer failed; ``__cause__`` holds the original error."""


class LearnerError(TorchGPVIError, RuntimeError):
    """The background learner process failed, hung or ended; its models cannot be waited for."""


class LearnerTimeoutError(LearnerError, TimeoutError):
    """Waiting for the background learner (``wait_learning``, ``flush``, ``save``) ran past its
    timeout, or its heartbeat stopped (a hung process): nothing was written or adopted."""


class CheckpointError(TorchGPVIError, ValueError):
    """A checkpoint file is corrupt, foreign or of an incompatible version."""


class TorchGPVIWarning(UserWarning):
    """Base class of torchgpvi's warnings."""


class NumericalWarning(TorchGPVIWarning):
    """A numerical problem was recovered (jitter added, a guard engaged)."""


class DivergenceWarning(NumericalWarning):
    """The value function's targets were growing without bound (clipped, or not applied)."""
