"""The learner-owning half of the agent's API: which learner runs, and waiting for it.

:class:`LearnerOwner` is a base of :class:`~torchgpvi.OnlineValueIteration`: it switches
between the in-process learner (the default: every transition learned in ``observe``) and the
learner process (the real-time pacing), hands over every transition not yet learned when it
switches, and waits for the process where a caller needs current models. It holds no state of
its own: ``learner``, ``num_steps``, ``q_function`` and ``action_grid`` are the agent's.
"""

from __future__ import annotations

from typing import Any

from torchgpvi.errors import InputValidationError, LearnerError
from torchgpvi.learning.base import Learner, LearnerStats
from torchgpvi.learning.inprocess import InProcessLearner
from torchgpvi.learning.process import ProcessLearner

__all__ = ["LearnerOwner"]


class LearnerOwner:
    """Learner control for an agent (see the module docs)."""

    learner: Learner
    num_steps: int
    q_function: Any
    action_grid: Any
    reward: Any
    logger: Any

    @property
    def learner_stats(self) -> LearnerStats:
        """Where the :attr:`learner` stands (:class:`~torchgpvi.learning.LearnerStats`)."""
        return self.learner.stats

    @property
    def learner_errors(self) -> list[str]:
        """Every learner failure so far (each was warned about once)."""
        return self.learner.errors

    def models_adopted(self) -> None:
        """Called by a learner after it put models computed elsewhere into GP^d / GP^v:
        prepares ``act``'s constants now rather than in the next ``act``."""
        self.q_function.prepare(self.action_grid)

    def adopt_published(self) -> bool:
        """Adopt the newest models the learner published (never blocks; ``False`` with the
        in-process learner, whose models are always current).
        :func:`~torchgpvi.realtime.run_realtime` calls it in each tick's slack, just before
        the next tick (after polling :meth:`learner_caught_up`)."""
        return self.learner.adopt()

    def learner_caught_up(self) -> bool:
        """Whether published models include every observed transition (always with the
        in-process learner); never blocks."""
        return self.learner.caught_up()

    @property
    def learns_reward(self) -> bool:
        """Whether the agent learns the env's reward (GP^r: it was given no closed-form
        reward, :mod:`torchgpvi.learned_reward`)."""
        return bool(getattr(self.reward, "learned", False))

    def close(self) -> None:
        """Stop a learner process and close the logger (idempotent; returns within about a
        second)."""
        self.learner.close()
        self.logger.close()

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start_learning(self) -> None:
        """Learn in a background process from now on (the real-time pacing; a no-op if one
        runs): ``observe`` only sends, ``act`` answers from published models. After a
        failure it starts a new process, which first learns every transition the old one
        missed.

        Raises:
            LearnerError: if the process does not start (the learner in use stays).
            InputValidationError: naming ``background`` for an agent that learns the env's
                reward (the learner process does not learn GP^r; learn in-process).
        """
        if self.learns_reward:
            raise InputValidationError(
                "background: the learner process does not learn the env's reward (GP^r); "
                "learn in-process (background=False) or give a closed-form reward"
            )
        old = self.learner
        if old.background and old.alive:
            return
        pending = old.detach() if old.background else None
        learned = pending[0][0] if pending else self.learner_stats.transitions
        dropped = self.learner_stats.dropped
        if not old.background:
            learned = self.num_steps
        try:
            self.learner = ProcessLearner(self, pending, learned=learned, dropped=dropped)
        except LearnerError:
            if pending:  # nothing is lost: learn them here
                self._learn_here(pending)
            raise

    def restart_learning(self) -> None:
        """Start a new learner process after a failure, from the models in use; it learns the
        transitions observed since those models were published first."""
        self.start_learning()

    def stop_learning(self, timeout: float | None = None) -> None:
        """Learn in ``observe`` again (the in-process learner; idempotent). A running learner
        process is waited for (``timeout``); whatever it did not learn (it had failed, hung or
        timed out) is learned here, so no transition is lost."""
        old = self.learner
        if not old.background:
            return
        if old.alive:
            try:
                old.flush(timeout)
            except LearnerError:
                pass  # hung or failed: its transitions are learned below
        pending = old.detach()
        self.learner = InProcessLearner(self)
        self.learner.stats.dropped = old.stats.dropped
        self._learn_here(pending)

    def _learn_here(self, pending: Any) -> None:
        """Learn handed-over transitions in this process (nothing observed is lost)."""
        if not pending:
            return
        self.num_steps = pending[0][0]
        for _, s, a, s1, constrained in pending:
            self.learner.observe(s, a, s1, constrained=constrained)

    def wait_learning(self, timeout: float | None = None) -> None:
        """Block until the models in use include every observed transition (for evaluations
        between episodes, checkpoints, tests; never in a control loop). A no-op with the
        in-process learner.

        Args:
            timeout: seconds (default ``config.learner.flush_timeout``).

        Raises:
            LearnerError: if the learner process has failed (its models miss transitions:
                :meth:`restart_learning`).
            LearnerTimeoutError: past ``timeout``, or as soon as its heartbeat stops.
        """
        self.learner.flush(timeout)
