"""Background hyperparameter training for online GPs (paper Section IV: "thread-based").

The trainer never touches the model the control loop uses. Each round it takes a consistent
snapshot of the support data and the current hyperparameters, fits a *private* GP by Adam on the
exact marginal likelihood, and offers the result to the :class:`~torchgpvi.gp.online.OnlineGP`,
which swaps it in at the start of its next call, in the caller's thread. The control thread
therefore sees the old set or the new set, never a mix, and waits at most for one
``load_state_dict`` (about 0.3 ms) plus one refactorisation at its next prediction.

**One failure path.** An exception in the thread ends that thread and is stored; the last good
hyperparameters stay in use. :meth:`HyperparameterTrainer.poll` raises it once as
:class:`~torchgpvi.errors.TrainerError` (so does leaving a ``with trainer:`` block); the trainer
stays :attr:`~HyperparameterTrainer.failed` until :meth:`HyperparameterTrainer.restart`, and
``start()`` or ``step()`` on a failed trainer raise :class:`~torchgpvi.errors.TrainerError`
instead of silently starting again. Nothing else reports the failure (the owner of the trainer
decides how to tell its user). A synchronous :meth:`~HyperparameterTrainer.step` that fails
raises at once and leaves the trainer usable.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Generator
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


def _exhaust(gen: Generator[None, None, TrainingRound | None]) -> TrainingRound | None:
    """Run a round generator to its end; its return value."""
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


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
        steps: Adam steps per round (L-BFGS iterations).
        lr: Adam learning rate (L-BFGS uses 1, the usual first trial step of its line search).
        min_points: rounds are skipped while the support set is smaller.
        interval: seconds to wait between background rounds.
        fit_fn: ``fit_fn(gp, steps, lr) -> losses``; the default is ``gp.fit`` (a hook for
            custom objectives and for fault-injection tests).
        optimizer: the default fit's, ``"adam"`` or ``"lbfgs"``
            (:meth:`~torchgpvi.gp.model.SEKernelGP.fit`).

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
        optimizer: str = "adam",
    ) -> None:
        if not isinstance(target, OnlineGP):
            raise InputValidationError(f"target: expected an OnlineGP, got {type(target).__name__}")
        self.target = target
        self.steps = V.check_int(steps, "steps", minimum=1)
        self.lr = V.check_positive(lr, "lr")
        self.min_points = V.check_int(min_points, "min_points", minimum=1)
        self.interval = V.check_nonnegative(interval, "interval")
        self.fit_fn: FitFn = fit_fn or _default_fit
        if optimizer not in ("adam", "lbfgs"):
            raise InputValidationError(
                f"optimizer: expected one of 'adam', 'lbfgs', got {optimizer!r}"
            )
        self.optimizer = optimizer
        self.history: list[TrainingRound] = []
        self.errors: list[BaseException] = []
        self._error: BaseException | None = None  # a background failure, until restart()
        self._reported = False  # whether poll() has raised it
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_version: int | None = None

    # ----------------------------------------------------------------- core
    def _round(self, interruptible: bool = False) -> TrainingRound | None:
        """Snapshot, fit a private copy, return its state (not yet offered)."""
        return _exhaust(self._round_iter(interruptible, None))

    def _round_iter(
        self, interruptible: bool, slice_steps: int | None
    ) -> Generator[None, None, TrainingRound | None]:
        """:meth:`_round` as a generator that yields after every ``slice_steps`` Adam steps
        (``None``: never) and returns the round."""
        tgt = self.target
        snap = tgt.snapshot()
        X, Y, version, start = snap.inputs, snap.targets, snap.version, snap.hyperparameters
        if X.shape[0] < self.min_points:
            return None
        t0 = time.perf_counter()
        # Fit in standardised units: targets divided by their root mean square per output (no
        # shift, the zero prior mean stays), signal and noise variances by its square. Adam's
        # step size is then meaningful whatever the targets' scale (value targets reach -1e2 and
        # the softplus-parametrised outputscale would need thousands of steps to follow).
        rms = Y.square().mean(0).sqrt().clamp_min(1e-12)  # k
        floor = float(tgt.gp.config.noise_floor)
        # per-output floors: clamp below
        cfg = dataclasses.replace(tgt.gp.config, noise_floor=floor / float(rms.square().max()))
        gp = GaussianProcess.from_config(X, Y / rms, cfg, dtype=tgt.dtype, device=tgt.device)
        if snap.n_trained > 0:  # continue from the published hyperparameters
            gp.set_hyperparameters(
                lengthscale=start.lengthscale,
                outputscale=start.outputscale / rms.square(),
                noise=(start.noise / rms.square()).clamp_min(cfg.noise_floor * 1.01),
            )
        # (first round: the data-driven initialisation GaussianProcess did on construction)
        lr = self.lr if self.optimizer == "adam" else 1.0
        if self.optimizer != "adam":
            slice_steps = None  # an L-BFGS fit runs whole (its losses come after it)
        if self.fit_fn is _default_fit and interruptible:  # stop() interrupts a round
            losses = gp.fit(
                steps=self.steps, lr=lr, should_stop=self._stop.is_set, optimizer=self.optimizer
            )
            if self._stop.is_set():
                return None
        elif self.fit_fn is _default_fit:  # in slices (none with slice_steps=None)
            steps = []
            fit = gp.fit_iter(self.steps, lr, optimizer=self.optimizer)
            for i, loss in enumerate(fit):
                steps.append(loss)
                if slice_steps and (i + 1) % slice_steps == 0 and i + 1 < self.steps:
                    yield  # the caller's turn; the private copy waits
            losses = torch.stack(steps).tolist() if steps else []
        else:
            losses = self.fit_fn(gp, self.steps, self.lr)
        if not all(bool(torch.isfinite(p).all()) for p in gp.parameters()) or (
            losses and not math.isfinite(losses[-1])
        ):
            raise NumericalError("hyperparameter fit produced non-finite values; not published")
        h = gp.hyperparameters()
        out = tgt.gp.spawn(X[:0], Y[:0])  # the target's parametrisation and constraints
        out.set_hyperparameters(
            lengthscale=h.lengthscale,
            outputscale=h.outputscale * rms.square(),
            noise=(h.noise * rms.square()).clamp_min(floor * 1.01),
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
            TrainerError: if the round failed (the old hyperparameters stay in use; the trainer
                stays usable), if the background thread is running, or if it failed and
                :meth:`restart` was not called.
        """
        return _exhaust(self._step_slices(None))

    def step_iter(self, slice_steps: int) -> Generator[None, None, TrainingRound | None]:
        """:meth:`step` in slices of ``slice_steps`` Adam steps: a generator that yields
        between slices, so its owner can do other work in between (the background learner
        takes queued transitions). The round fits the snapshot taken at its first slice; its
        hyperparameters are in use when the generator is exhausted, and its value (the
        ``StopIteration`` value, or ``yield from``'s) is :meth:`step`'s. Exhausted, it
        computes exactly what :meth:`step` does on the same snapshot.

        Args:
            slice_steps: Adam steps per slice (>= 1).

        Raises:
            InputValidationError: naming ``slice_steps`` (at once).
            TrainerError: as :meth:`step` (while the generator runs).
        """
        V.check_int(slice_steps, "slice_steps", minimum=1)
        return self._step_slices(slice_steps)

    def _step_slices(self, slice_steps: int | None) -> Generator[None, None, TrainingRound | None]:
        """:meth:`step`'s checks, round and hand-over; yields between slices (``None``: never)."""
        if self.running:
            raise TrainerError("step: the background thread is running; stop() it first")
        self._refuse_if_failed("step")
        try:
            rnd = yield from self._round_iter(False, slice_steps)
        except Exception as exc:
            self.errors.append(exc)
            raise TrainerError(f"hyperparameter training failed: {exc}") from exc
        if rnd is not None:
            self.target.offer_hyperparameters(self._pending_state)
            self.target.apply_offered()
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
        except BaseException as exc:  # stored; poll() raises it, never swallowed
            self.errors.append(exc)
            self._reported = False
            self._error = exc

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def failed(self) -> bool:
        """True from a background failure until :meth:`restart` (polled or not)."""
        return self._error is not None

    def _refuse_if_failed(self, what: str) -> None:
        if self._error is not None:
            raise TrainerError(
                f"{what}: the trainer failed ({type(self._error).__name__}: {self._error}); "
                "call restart() to try again"
            ) from self._error

    def start(self) -> HyperparameterTrainer:
        """Start the background thread (a no-op if running).

        Raises:
            TrainerError: if the trainer failed and :meth:`restart` was not called.
        """
        self._refuse_if_failed("start")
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

    def restart(self, *, background: bool = True) -> HyperparameterTrainer:
        """Clear a failure (polled or not) and start the background thread again.

        Args:
            background: False only clears the failure (for synchronous :meth:`step` use).
        """
        self.stop()
        self._error = None
        self._reported = False
        self._last_version = None
        return self.start() if background else self

    def poll(self) -> None:
        """Raise :class:`TrainerError` if the background thread has failed, once per failure.

        The trainer stays :attr:`failed` afterwards, until :meth:`restart`.
        """
        if self._error is not None and not self._reported:
            self._reported = True
            exc = self._error
            raise TrainerError(f"background hyperparameter training failed: {exc}") from exc

    def __enter__(self) -> HyperparameterTrainer:
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()
        if exc_type is None:
            self.poll()
