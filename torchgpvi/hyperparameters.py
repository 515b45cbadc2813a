"""When the agent's GPs get new hyperparameters: the schedule of their trainers.

One :class:`~torchgpvi.gp.HyperparameterTrainer` per model (GP^d, GP^v); a synchronous round of
each runs at the transitions :meth:`TrainingConfig.due <torchgpvi.config.TrainingConfig.due>`
names (every ``TrainingConfig.every`` transitions, or at doubling data sizes with
``schedule="doubling"``; GP^v's only up to ``TrainingConfig.value_until`` where that is set),
warm-started from the hyperparameters in use, in the thread that learns — the caller's in
the deterministic mode, the learner process's in the background mode
(:mod:`torchgpvi.learning.worker`), so a round never blocks control there.

**One failure path.** A round that fails is recorded in :attr:`HyperparameterSchedule.errors`,
logged under ``errors/trainer_<model>`` and warned about once
(:class:`~torchgpvi.errors.TorchGPVIWarning`); the last good hyperparameters stay in use and the
next round tries again.
"""

from __future__ import annotations

import warnings
from collections.abc import Generator, Mapping

from torchgpvi.config import TrainingConfig
from torchgpvi.errors import TorchGPVIWarning, TrainerError
from torchgpvi.gp import HyperparameterTrainer, OnlineGP
from torchgpvi.logging import Logger, NullLogger

__all__ = ["HyperparameterSchedule"]


class HyperparameterSchedule:
    """The trainers of named online GPs and when they run.

    Args:
        models: e.g. ``{"dynamics": gp_d, "value": gp_v}``.
        config: when rounds fall due, their steps, learning rate and optimizer.
        logger: receives ``errors/trainer_<name>`` texts (settable later).
    """

    def __init__(
        self, models: Mapping[str, OnlineGP], config: TrainingConfig, logger: Logger | None = None
    ) -> None:
        self.config = config
        self.models = dict(models)
        self.trainers = {
            name: HyperparameterTrainer(
                gp,
                steps=config.steps,
                lr=config.lr,
                min_points=config.min_points,
                optimizer=config.optimizer,
            )
            for name, gp in self.models.items()
        }
        self.logger: Logger = logger if logger is not None else NullLogger()
        self.errors: list[BaseException] = []
        self.paused_until = 0  # no round is due before this many transitions (pause_until)

    def pause_until(self, num_steps: int) -> None:
        """Skip every round due before ``num_steps`` transitions (e.g. after a detected change
        of the dynamics, until post-change data dominate: :mod:`torchgpvi.change_detection`).
        In-process rounds only: a learner process runs its own schedule."""
        self.paused_until = max(self.paused_until, int(num_steps))

    def after_step(self, num_steps: int) -> None:
        """Called once per learned transition (``num_steps`` counts them, from 1): the round
        due there, if any (:meth:`due`)."""
        if self.due(num_steps) and num_steps >= self.paused_until:
            self.train_round(num_steps)

    def due(self, num_steps: int) -> bool:
        """Whether a round falls due at the ``num_steps``-th transition
        (:meth:`TrainingConfig.due <torchgpvi.config.TrainingConfig.due>`)."""
        return self.config.due(num_steps)

    def rounds_until(self, num_steps: int) -> int:
        """How many rounds fell due in the first ``num_steps`` transitions
        (:meth:`TrainingConfig.rounds_until <torchgpvi.config.TrainingConfig.rounds_until>`;
        a process that merges late rounds compares it with the rounds it started)."""
        return self.config.rounds_until(num_steps)

    def _active(self, due_point: int | None) -> dict[str, HyperparameterTrainer]:
        """The trainers that take part in the round due at ``due_point`` transitions
        (``None``: all; :meth:`~torchgpvi.config.TrainingConfig.trains`)."""
        if due_point is None:
            return self.trainers
        if due_point < self.paused_until:
            return {}
        return {n: tr for n, tr in self.trainers.items() if self.config.trains(n, due_point)}

    def train_round(self, due_point: int | None = None) -> None:
        """One synchronous round of every trainer (of those that train at ``due_point``
        transitions, e.g. not GP^v's after ``TrainingConfig.value_until``; ``None``: all); a
        failure is reported once and the last good hyperparameters stay in use."""
        for name, tr in self._active(due_point).items():
            try:
                tr.step()
            except TrainerError as exc:
                self.report(name, exc)

    def round_iter(
        self, slice_steps: int, due_point: int | None = None
    ) -> Generator[None, None, None]:
        """:meth:`train_round` in slices of ``slice_steps`` Adam steps (see
        :meth:`~torchgpvi.gp.HyperparameterTrainer.step_iter`): a generator that yields between
        slices; each model's new hyperparameters are in use as soon as its fit ends, and a
        failure is reported as in :meth:`train_round`. Exhausted, it computes what
        :meth:`train_round` does on the same data."""
        gens = {name: tr.step_iter(slice_steps) for name, tr in self._active(due_point).items()}
        return self._slices(gens)

    def _slices(
        self, gens: Mapping[str, Generator[None, None, object]]
    ) -> Generator[None, None, None]:
        for name, gen in gens.items():
            try:
                yield from gen
            except TrainerError as exc:
                self.report(name, exc)

    def report(self, name: str, exc: BaseException) -> None:
        """Record, log and warn about one failure of ``name``'s training (once)."""
        self.errors.append(exc)
        self.logger.record_text(f"errors/trainer_{name}", str(exc))
        warnings.warn(
            f"{name} hyperparameter training failed ({exc}); controlling with the last good "
            "hyperparameters",
            TorchGPVIWarning,
            stacklevel=4,
        )
