"""The in-process learner: Algorithm 1's learning inside ``observe`` (the default).

Every transition is learned before ``observe`` returns, in the caller's thread: GP^d's addition
or eq. 9 projection, GP^v's addition, ``config.sweeps`` backups and the hyperparameter rounds
due. A run is bit-for-bit reproducible for a seed, and no transition can be lost. This is the
pacing of every loop that is not bound to the wall clock: ``learn``, ``rollout``, a hand loop
on a simulator, the tests and the benchmarks.
"""

from __future__ import annotations

import contextlib
from typing import Any

from torchgpvi.learning.base import LearnerStats, StepInfo, unchanged_threads

__all__ = ["InProcessLearner"]


class InProcessLearner:
    """Learns each transition in :meth:`observe`.

    Args:
        agent: the owning :class:`~torchgpvi.OnlineValueIteration` (its public steps are
            called: :meth:`~torchgpvi.OnlineValueIteration.check_transition` and
            :meth:`~torchgpvi.OnlineValueIteration.learn_transition`).
    """

    background = False

    def __init__(self, agent: Any) -> None:
        self._agent = agent
        self.stats = LearnerStats(transitions=agent.num_steps)
        self.errors: list[str] = []

    def observe(
        self,
        state: Any,
        action: Any,
        next_state: Any,
        adopt: bool = True,
        constrained: bool = False,
        reward: float | None = None,
    ) -> StepInfo:
        """Validate, then learn one transition (``d`` / ``da`` / ``d``; ``adopt`` is ignored:
        the models are always current; ``constrained``: kept out of GP^d; ``reward``: the
        step's checked reward, for an agent that learns it).

        Raises:
            InputValidationError: naming the bad argument; nothing changed.
        """
        agent = self._agent
        s, a, s1 = agent.check_transition(state, action, next_state)
        info = agent.learn_transition(
            s,
            a,
            s1,
            sweeps=agent.config.sweeps,
            train=True,
            constrained=constrained,
            reward=reward,
        )
        st = self.stats
        st.transitions = agent.num_steps
        st.sweeps = agent.num_sweeps
        return info

    def adopt(self) -> bool:
        """Nothing to adopt: the models are the learner's own."""
        return False

    def caught_up(self) -> bool:
        """Always: ``observe`` returns after learning."""
        return True

    def flush(self, timeout: float | None = None) -> None:
        """Nothing waits: a no-op."""

    def close(self) -> None:
        """Nothing to release: a no-op."""

    def control_threads(self) -> contextlib.AbstractContextManager[None]:
        """Leaves torch's thread count as the user set it."""
        return unchanged_threads()
