"""Hyperparameter training rounds for online GPs (paper Section IV).

A round never fits the model in use. It takes a :meth:`~torchgpvi.gp.online.OnlineGP.snapshot`
of the support data and the current hyperparameters, fits a *private* GP by Adam (or L-BFGS) on
the exact marginal likelihood in standardised units, and hands the result to the
:class:`~torchgpvi.gp.online.OnlineGP` (:meth:`~torchgpvi.gp.online.OnlineGP.use_trained`),
which refactorises once. Rounds run in the owner's thread, whole
(:meth:`HyperparameterTrainer.step`) or in slices between which the owner does other work
(:meth:`HyperparameterTrainer.step_iter`: the learner process takes queued transitions in
between). Background training is the learner
process's business (:mod:`torchgpvi.learning`), not a thread of this class.

**Failures.** A round that fails raises :class:`~torchgpvi.errors.TrainerError` at once; the old
hyperparameters stay in use and the trainer stays usable. A fit that produces non-finite values
is not used.
"""

from __future__ import annotations

import dataclasses
import math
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
    """Trains an :class:`OnlineGP`'s hyperparameters in rounds, in the owner's thread.

    Args:
        target: the online GP to train.
        steps: Adam steps per round (L-BFGS iterations).
        lr: Adam learning rate (L-BFGS uses 1, the usual first trial step of its line search).
        min_points: rounds are skipped while the support set is smaller.
        fit_fn: ``fit_fn(gp, steps, lr) -> losses``; the default is ``gp.fit`` (a hook for
            custom objectives and for fault-injection tests).
        optimizer: the default fit's, ``"adam"`` or ``"lbfgs"``
            (:meth:`~torchgpvi.gp.model.SEKernelGP.fit`).
    """

    def __init__(
        self,
        target: OnlineGP,
        *,
        steps: int = 50,
        lr: float = 0.05,
        min_points: int = 3,
        fit_fn: FitFn | None = None,
        optimizer: str = "adam",
    ) -> None:
        if not isinstance(target, OnlineGP):
            raise InputValidationError(f"target: expected an OnlineGP, got {type(target).__name__}")
        self.target = target
        self.steps = V.check_int(steps, "steps", minimum=1)
        self.lr = V.check_positive(lr, "lr")
        self.min_points = V.check_int(min_points, "min_points", minimum=1)
        self.fit_fn: FitFn = fit_fn or _default_fit
        if optimizer not in ("adam", "lbfgs"):
            raise InputValidationError(
                f"optimizer: expected one of 'adam', 'lbfgs', got {optimizer!r}"
            )
        self.optimizer = optimizer
        self.history: list[TrainingRound] = []
        self.errors: list[BaseException] = []
        self._last_version: int | None = None

    # ----------------------------------------------------------------- core
    def _round_iter(self, slice_steps: int | None) -> Generator[None, None, TrainingRound | None]:
        """Snapshot, fit a private copy (its state kept, not yet used), return the round; a
        generator that yields after every ``slice_steps`` Adam steps (``None``: never)."""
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
        if self.fit_fn is _default_fit:  # in slices (none with slice_steps=None)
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
                stays usable).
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
        try:
            rnd = yield from self._round_iter(slice_steps)
        except Exception as exc:
            self.errors.append(exc)
            raise TrainerError(f"hyperparameter training failed: {exc}") from exc
        if rnd is not None:
            self.target.use_trained(self._pending_state)
        return rnd
