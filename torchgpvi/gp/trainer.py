"""Background hyperparameter training for online GPs (paper Section IV: "thread-based").

The trainer never touches the model the control loop uses. Each round it takes a consistent
snapshot of the support data and the current hyperparameters, fits a *private* GP by Adam on the
exact marginal likelihood, and offers the result to the :class:`~torchgpvi.gp.online.OnlineGP`,
which swaps it in at the start of its next call, in the caller's thread. The control thread
therefore sees the old set or the new set, never a mix, and waits at most for one
``load_state_dict`` (about 0.3 ms) plus one refactorisation at its next prediction.

Failures are never swallowed: an exception in the thread ends that thread, keeps the last good
hyperparameters in use, is warned about by the ``OnlineGP`` at its next call, and is re-raised as
:class:`~torchgpvi.errors.TrainerError` by :meth:`HyperparameterTrainer.poll` (and on ``stop``
through the context manager). :meth:`HyperparameterTrainer.restart` starts a fresh thread.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError, NumericalError, TrainerError
from torchgpvi.gp.exact import GaussianProcess
from torchgpvi.gp.online import OnlineGP

__all__ = ["HyperparameterTrainer", "TrainingRound"]

FitFn = Callable[[GaussianProcess, int, float], list[float]]


def _default_fit(gp: GaussianProcess, steps: int, lr: float) -> list[float]:
    return gp.fit(steps=steps, lr=lr)


@dataclass(frozen=True)
class TrainingRound:
    """What one round did: data size and version it used, final loss, wall time (s)."""

    n: int
    data_version: int
    loss: float
    seconds: float


class HyperparameterTrainer:
    """Trains an :class:`OnlineGP`'s hyperparameters, in a thread or synchronously.

    Args:
        target: the online GP to train.
        steps: Adam steps per round.
        lr: Adam learning rate.
        min_points: rounds are skipped while the support set is smaller.
        interval: seconds to wait between background rounds.
        fit_fn: ``fit_fn(gp, steps, lr) -> losses``; the default is ``gp.fit`` (a hook for
            custom objectives and for fault-injection tests).
        min_noise_ratio: lower bound of the published noise-to-signal variance ratio
            ``noise / outputscale`` per output (``0`` = none). The fitted noise is raised to
            ``min_noise_ratio * outputscale`` where it is below; scale-free, so it means the
            same whatever the targets' units. A regulariser for GPs fitted to bootstrapped
            targets (the value GP), whose likelihood can drive the noise towards zero.

    Use either ``start()``/``stop()`` (or ``with trainer:``) for background training, or call
    :meth:`step` from the owner's thread for reproducible runs.
    """

    def __init__(
        self,
        target: OnlineGP,
        *,
        steps: int = 50,
        lr: float = 0.05,
        min_points: int = 3,
        interval: float = 0.0,
        fit_fn: FitFn | None = None,
        min_noise_ratio: float = 0.0,
    ) -> None:
        if not isinstance(target, OnlineGP):
            raise InputValidationError(f"target: expected an OnlineGP, got {type(target).__name__}")
        self.target = target
        self.steps = V.check_int(steps, "steps", minimum=1)
        self.lr = V.check_positive(lr, "lr")
        self.min_points = V.check_int(min_points, "min_points", minimum=1)
        self.interval = V.check_nonnegative(interval, "interval")
        self.fit_fn: FitFn = fit_fn or _default_fit
        self.min_noise_ratio = V.check_nonnegative(min_noise_ratio, "min_noise_ratio")
        self.history: list[TrainingRound] = []
        self.errors: list[BaseException] = []
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_version: int | None = None

    # ----------------------------------------------------------------- core
    def _round(self, interruptible: bool = False) -> TrainingRound | None:
        """Snapshot, fit a private copy, return its state (not yet offered)."""
        tgt = self.target
        with tgt._lock:
            X = tgt.gp.train_x.clone()
            Y = tgt.gp.train_y.clone()
            version = tgt.data_version
            start = tgt.gp.hyperparameters()  # detached copies
            warm = tgt.n_trained > 0
        if X.shape[0] < self.min_points:
            return None
        t0 = time.perf_counter()
        cfg = dict(tgt.gp._config)
        # Fit in standardised units: targets divided by their root mean square per output (no
        # shift, the zero prior mean stays), signal and noise variances by its square. Adam's
        # step size is then meaningful whatever the targets' scale (value targets reach -1e2 and
        # the softplus-parametrised outputscale would need thousands of steps to follow).
        Y2 = Y.unsqueeze(-1) if Y.ndim == 1 else Y
        rms = Y2.square().mean(0).sqrt().clamp_min(1e-12)  # k
        floor = float(cfg["noise_floor"])
        cfg["noise_floor"] = floor / float(rms.square().max())  # per-output floors: clamp below
        gp = GaussianProcess(
            X,
            (Y2 / rms)[:, 0] if Y.ndim == 1 else Y2 / rms,
            dtype=tgt.dtype,
            device=tgt.device,
            **cfg,
        )
        if warm:  # continue from the published hyperparameters
            gp.set_hyperparameters(
                lengthscale=start.lengthscale,
                outputscale=start.outputscale / rms.square(),
                noise=(start.noise / rms.square()).clamp_min(cfg["noise_floor"] * 1.01),
            )
        # (first round: the data-driven initialisation GaussianProcess did on construction)
        if self.fit_fn is _default_fit and interruptible:  # stop() interrupts a round
            losses = gp.fit(steps=self.steps, lr=self.lr, should_stop=self._stop.is_set)
            if self._stop.is_set():
                return None
        else:
            losses = self.fit_fn(gp, self.steps, self.lr)
        if not all(bool(torch.isfinite(p).all()) for p in gp.parameters()) or (
            losses and not math.isfinite(losses[-1])
        ):
            raise NumericalError("hyperparameter fit produced non-finite values; not published")
        h = gp.hyperparameters()
        noise = torch.maximum(h.noise, self.min_noise_ratio * h.outputscale)  # ratio: unitless
        out = tgt.gp.spawn(X[:0], Y[:0])  # the target's parametrisation and constraints
        out.set_hyperparameters(
            lengthscale=h.lengthscale,
            outputscale=h.outputscale * rms.square(),
            noise=(noise * rms.square()).clamp_min(floor * 1.01),
        )
        new_state = out.state_dict()
        self._pending_state = new_state
        self._last_version = version
        rnd = TrainingRound(
            int(X.shape[0]), version, losses[-1] if losses else math.nan, time.perf_counter() - t0
        )
        self.history.append(rnd)
        return rnd

    def step(self) -> TrainingRound | None:
        """One synchronous round in the caller's thread; the new hyperparameters are in use on
        return. Returns ``None`` if there were too few points.

        Raises:
            TrainerError: if the round failed (the old hyperparameters stay in use).
        """
        if self.running:
            raise TrainerError("step: the background thread is running; stop() it first")
        self.poll()
        try:
            rnd = self._round()
        except Exception as exc:
            self.errors.append(exc)
            raise TrainerError(f"hyperparameter training failed: {exc}") from exc
        if rnd is not None:
            self.target.offer_hyperparameters(self._pending_state)
            self.target._sync()
        return rnd

    # ----------------------------------------------------------- background
    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                if self.target.data_version == self._last_version:
                    self._stop.wait(max(self.interval, 0.01))
                    continue
                rnd = self._round(interruptible=True)
                if rnd is None:
                    self._stop.wait(max(self.interval, 0.01))
                    continue
                self.target.offer_hyperparameters(self._pending_state)
                if self.interval:
                    self._stop.wait(self.interval)
        except BaseException as exc:  # reported, never swallowed
            self._error = exc
            self.errors.append(exc)
            self.target.report_trainer_failure(exc)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def failed(self) -> bool:
        """True while a background failure has not been collected by :meth:`poll`."""
        return self._error is not None

    def start(self) -> HyperparameterTrainer:
        """Start the background thread (a no-op if running)."""
        self.poll()
        if self.running:
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="torchgpvi-hyper", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the thread to stop and wait for it (it ends after its current Adam round)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise TrainerError(f"stop: the trainer thread did not end within {timeout} s")
            self._thread = None

    def restart(self) -> HyperparameterTrainer:
        """Clear a collected or pending failure and start again."""
        self.stop()
        self._error = None
        self._last_version = None
        return self.start()

    def poll(self) -> None:
        """Raise :class:`TrainerError` once if the background thread has failed."""
        if self._error is not None:
            exc, self._error = self._error, None
            raise TrainerError(f"background hyperparameter training failed: {exc}") from exc

    def __enter__(self) -> HyperparameterTrainer:
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()
        if exc_type is None:
            self.poll()
