"""When the agent's GPs get new hyperparameters: the schedule of their trainers.

One :class:`~torchgpvi.gp.HyperparameterTrainer` per model (GP^d, GP^v). In the deterministic
mode a synchronous round of each runs every ``TrainingConfig.every`` steps, in the caller's
thread; in the background mode the trainers run in threads and offer results that the models
swap in at their next call.

**One failure path.** A round that fails, synchronously or in a thread, is recorded in
:attr:`HyperparameterSchedule.errors`, logged under ``errors/trainer_<model>`` and warned about
once (:class:`~torchgpvi.errors.TorchGPVIWarning`); control continues on the last good
hyperparameters. A failed background trainer stays stopped until :meth:`restart` — later steps
never restart it silently.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

from torchgpvi.config import TrainingConfig
from torchgpvi.errors import TorchGPVIWarning, TrainerError
from torchgpvi.gp import HyperparameterTrainer, OnlineGP
from torchgpvi.logging import Logger, NullLogger

__all__ = ["HyperparameterSchedule"]


class HyperparameterSchedule:
    """The trainers of named online GPs and when they run.

    Args:
        models: e.g. ``{"dynamics": gp_d, "value": gp_v}``.
        config: rounds, steps, learning rate, background or not.
        logger: receives ``errors/trainer_<name>`` texts (settable later).
    """

    def __init__(
        self, models: Mapping[str, OnlineGP], config: TrainingConfig, logger: Logger | None = None
    ) -> None:
        self.config = config
        self.models = dict(models)
        self.trainers = {
            name: HyperparameterTrainer(
                gp, steps=config.steps, lr=config.lr, min_points=config.min_points
            )
            for name, gp in self.models.items()
        }
        self.logger: Logger = logger if logger is not None else NullLogger()
        self.errors: list[BaseException] = []

    @property
    def running(self) -> bool:
        """Whether any background trainer is running."""
        return any(tr.running for tr in self.trainers.values())

    def after_step(self, num_steps: int) -> None:
        """Called once per observed transition (``num_steps`` counts them, from 1)."""
        if self.config.background:
            self.start()
        elif not self.running and num_steps % self.config.every == 0:
            self.train_round()

    def train_round(self) -> None:
        """One synchronous round of every trainer; a failure is reported once and the last good
        hyperparameters stay in use."""
        for name, tr in self.trainers.items():
            try:
                tr.step()
            except TrainerError as exc:
                self._failed(name, exc)

    def start(self) -> None:
        """Start the background trainers that are neither running nor failed."""
        for tr in self.trainers.values():
            if not tr.running and not tr.failed:
                tr.start()

    def poll(self) -> None:
        """Report a background failure that happened since the last poll (once)."""
        for name, tr in self.trainers.items():
            try:
                tr.poll()
            except TrainerError as exc:
                self._failed(name, exc)

    def stop(self) -> None:
        """Stop the background trainers and put their last results in use.

        On return no thread is running, and hyperparameters a round offered just before it
        ended are applied (so they cannot land later, at an arbitrary call).
        """
        for tr in self.trainers.values():
            tr.stop()
        for gp in self.models.values():
            gp.apply_offered()
        self.poll()

    def restart(self) -> None:
        """Restart failed or stopped background trainers."""
        for tr in self.trainers.values():
            tr.restart()

    def _failed(self, name: str, exc: TrainerError) -> None:
        self.errors.append(exc)
        self.logger.record_text(f"errors/trainer_{name}", str(exc))
        warnings.warn(
            f"{name} hyperparameter training failed ({exc}); controlling with the last good "
            "hyperparameters (call restart_training() to try again)",
            TorchGPVIWarning,
            stacklevel=4,
        )
