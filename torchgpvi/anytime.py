"""The agent's side of the background learner (:mod:`torchgpvi.learner`): record, adopt, start,
stop, wait.

In background mode :meth:`~torchgpvi.OnlineValueIteration.observe` calls
:meth:`AnytimeMixin.record_transition`: the transition goes to the learner's queue (never
blocking) and the newest publication, if any, is adopted — both GPs' data, hyperparameters and
factors, so the next ``act`` answers from them without factorising. A learner failure is
reported once (a :class:`~torchgpvi.errors.TorchGPVIWarning`, ``learner_errors``,
``errors/learner``) and control continues on the last published models until
:meth:`AnytimeMixin.restart_learning`.
"""

from __future__ import annotations

import copy
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchgpvi import checkpoint
from torchgpvi.errors import TorchGPVIError, TorchGPVIWarning
from torchgpvi.learner import BackgroundLearner, Publication, adopt, merge

__all__ = ["AnytimeMixin", "LearnerStats"]


@dataclass
class LearnerStats:
    """Where the background learner stands, as of the last publication adopted.

    Attributes:
        transitions: transitions it had learned from (the agent has observed ``num_steps``).
        sweeps: sweeps it had done in all.
        published: ``time.monotonic()`` when those values were computed (``nan``: none yet).
        sweep_ms: the wall time of its last free-time sweep.
        adopted: publications adopted so far.
    """

    transitions: int = 0
    sweeps: int = 0
    published: float = float("nan")
    sweep_ms: float = float("nan")
    adopted: int = 0

    def age_s(self) -> float:
        """Seconds since the values in use were computed."""
        return time.monotonic() - self.published


class AnytimeMixin:
    """Background-learning methods of :class:`~torchgpvi.OnlineValueIteration`."""

    learner: BackgroundLearner | None
    learner_stats: LearnerStats
    learner_errors: list[str]
    _held_publication: Publication | None = None  # drained by learner_caught_up, not adopted

    def record_transition(
        self, s: np.ndarray, a: np.ndarray, s1: np.ndarray, adopt: bool = True
    ) -> Any:
        """Background mode's observe: queue the validated transition (``d`` / ``da`` / ``d``
        numpy arrays; the learner wraps the angles) and, if ``adopt``, adopt what was
        published; returns a ``StepInfo`` with the timings."""
        from torchgpvi.agent import StepInfo

        t0 = time.perf_counter()
        self.learner.send(s, a, s1)  # type: ignore[union-attr]
        self.num_steps += 1
        t1 = time.perf_counter()
        if adopt:
            self.adopt_published()
        t2 = time.perf_counter()
        timings = {"send": 1e3 * (t1 - t0), "adopt": 1e3 * (t2 - t1), "total": 1e3 * (t2 - t0)}
        for k, v in timings.items():
            self.logger.record(f"time/{k}_ms", v)
        return StepInfo(None, None, 0.0, timings)

    def adopt_published(self, pub: Publication | None = None) -> bool:
        """Adopt the learner's newest publication (or ``pub``) and prepare it for ``act``
        (:meth:`~torchgpvi.value_iteration.GridGreedy.prepare`: the constants are computed here
        rather than in the next ``act``); report a failure once. Never blocks.
        :func:`~torchgpvi.realtime.run_realtime` calls it in each tick's slack, just before
        the next tick (after polling :meth:`learner_caught_up`).

        Returns:
            whether new models were adopted.
        """
        learner = self.learner
        if learner is None:
            return False
        if pub is None:
            pub = learner.latest()
        held, self._held_publication = self._held_publication, None
        if held is not None:  # drained by learner_caught_up: older, its GPs count too
            pub = held if pub is None else merge(held, pub)
        if pub is not None:
            if pub.dynamics is not None:
                adopt(self.dynamics, pub.dynamics)
            if pub.value is not None:
                adopt(self.value, pub.value)
            self.grid_greedy.prepare(self.action_grid)  # act's constants, off the hot path
            self.guard.divergences, self.guard.reward_scale = pub.divergences, pub.reward_scale
            st = self.learner_stats
            st.transitions, st.sweeps, st.published = pub.transitions, pub.sweeps, pub.time
            st.sweep_ms = pub.sweep_ms
            st.adopted += 1
            for msg in pub.trainer_errors:
                self.hyper.report("learner", TorchGPVIError(msg))
        if learner.failed is not None and not learner.reported:
            learner.reported = True
            self.learner_errors.append(learner.failed)
            self.logger.record_text("errors/learner", learner.failed)
            warnings.warn(
                "the background learner failed; controlling with the last published models "
                f"(call restart_learning() to try again): {learner.failed.splitlines()[0]}",
                TorchGPVIWarning,
                stacklevel=4,
            )
        return pub is not None

    def learner_caught_up(self) -> bool:
        """Whether the learner has published models that include every transition sent to it
        (or has failed, or there is none). Takes what it has published meanwhile without
        adopting it (the next :meth:`adopt_published` does); never blocks.
        :func:`~torchgpvi.realtime.run_realtime` polls it in a tick's slack so that the tick's
        action comes from models that include the previous transition."""
        learner = self.learner
        if learner is None:
            return True
        pub = learner.latest()
        if pub is not None:
            held = self._held_publication
            self._held_publication = pub if held is None else merge(held, pub)
        return learner.failed is not None or learner.learned >= learner.sent

    def start_learning(self) -> None:
        """Start the background learner from the agent's current models (a no-op if one
        runs); ``observe`` then only records and ``act`` answers from published models."""
        if self.learner is not None and self.learner.alive and self.learner.failed is None:
            return
        if self.learner is not None:
            self.learner.close()
        self._held_publication = None
        lc = self.config.learner
        payload = checkpoint.payload(self)
        payload["config"] = self.config.replace(background=False).to_dict()
        payload["reward_module"] = copy.deepcopy(self.reward).cpu()
        payload["device"] = str(self.device)
        self.learner = BackgroundLearner(
            payload, threads=lc.threads, start_timeout=lc.start_timeout, max_backlog=lc.max_backlog
        )

    def stop_learning(self) -> None:
        """Stop the background learner (idempotent); the models in use stay, and ``observe``
        learns synchronously again (the deterministic mode)."""
        if self.learner is not None:
            self.learner.close()
            self.learner = None
        self._held_publication = None

    def restart_learning(self) -> None:
        """Start a new learner after a failure, from the models in use (the last published)."""
        self.start_learning()

    def wait_learning(self, timeout: float = 60.0) -> None:
        """Block until the learner has learned from every observed transition and its models
        are in use (for evaluations between episodes, checkpoints, tests; never in a control
        loop). A no-op in the deterministic mode."""
        if self.learner is not None:
            self.adopt_published(self.learner.flush(timeout))
