"""The learner contract: what the agent asks of the strategy that decides *when* it learns.

:class:`~torchgpvi.OnlineValueIteration` owns exactly one :class:`Learner`; only the agent
knows the order of Algorithm 1's steps (:meth:`~torchgpvi.OnlineValueIteration.learn_transition`,
:meth:`~torchgpvi.OnlineValueIteration.sweep`, the hyperparameter rounds), a learner decides
only when and where they run:

* :class:`~torchgpvi.learning.InProcessLearner` (the default): every transition is learned in
  ``observe``, in the caller's thread. Bit-for-bit reproducible, and right for every loop that
  is not bound to the wall clock (``learn``, ``rollout``, a hand loop on a simulator, tests).
* :class:`~torchgpvi.learning.ProcessLearner` (``background=True``; ``run_realtime`` and
  ``--realtime HZ``): a learner process learns while the control loop acts; ``act`` and
  ``observe`` never wait. Every transition reaches GP^d; when the learner falls behind it
  batches them and skips sweeps and rounds, never data.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import torch

__all__ = ["Learner", "LearnerStats", "StepInfo"]


@dataclass
class StepInfo:
    """What :meth:`~torchgpvi.OnlineValueIteration.observe` did (for logging and tests).

    Attributes:
        added_dynamics, added_value: whether the transition joined GP^d's / GP^v's support set
            (``None``: decided in the learner process).
        clipped_fraction: the fraction of GP^v targets the value guard clipped in the last
            sweep.
        sweeps: sweeps run inside this call (0 with the process learner).
        timings_ms: wall time of each part (ms).
    """

    added_dynamics: bool | None
    added_value: bool | None
    clipped_fraction: float
    timings_ms: dict[str, float] = field(default_factory=dict)
    sweeps: int = 0


@dataclass
class LearnerStats:
    """Where the learner stands, as of the models in use.

    Attributes:
        transitions: transitions the models in use have learned from (the agent has observed
            ``num_steps``; the two differ only with the process learner, while it catches up).
        sweeps: sweeps the learner has run in all.
        published: ``time.monotonic()`` when the models in use were computed (``nan``: not yet
            published by a process learner; the in-process learner's are always current).
        sweep_ms: the wall time of the process learner's last free-time sweep.
        adopted: publications adopted so far.
        dropped: transitions lost because the learner was dead and more than
            ``learner.max_backlog`` waited for it (counted, and warned about once).
    """

    transitions: int = 0
    sweeps: int = 0
    published: float = float("nan")
    sweep_ms: float = float("nan")
    adopted: int = 0
    dropped: int = 0

    def age_s(self) -> float:
        """Seconds since the values in use were computed."""
        return time.monotonic() - self.published


@runtime_checkable
class Learner(Protocol):
    """The strategy that learns the agent's transitions (see the module docs).

    Attributes:
        background: whether learning runs outside the caller (the real-time pacing).
        stats: the :class:`LearnerStats`.
        errors: messages of learner failures so far (each warned about once).
    """

    background: bool
    stats: LearnerStats
    errors: list[str]

    def observe(
        self,
        state: Any,
        action: Any,
        next_state: Any,
        adopt: bool = True,
        constrained: bool = False,
        reward: float | None = None,
    ) -> StepInfo:
        """Learn (or queue) one transition; validated by the agent before anything changes.
        ``constrained``: keep it out of GP^d; ``reward``: the step's checked reward, given
        only for an agent that learns it (the agent's ``observe``)."""
        ...

    def adopt(self) -> bool:
        """Take the newest models the learner has published; never blocks."""
        ...

    def caught_up(self) -> bool:
        """Whether published models include every transition observed; never blocks."""
        ...

    def flush(self, timeout: float | None = None) -> None:
        """Block until the models in use include every observed transition."""
        ...

    def close(self) -> None:
        """Stop learning and release what the learner holds (idempotent)."""
        ...

    def control_threads(self) -> contextlib.AbstractContextManager[None]:
        """The torch thread setting ``act`` and ``predict`` run under."""
        ...


@contextlib.contextmanager
def unchanged_threads() -> Iterator[None]:
    """The in-process learner's :meth:`Learner.control_threads`: nothing changes."""
    yield


@contextlib.contextmanager
def at_threads(n: int) -> Iterator[None]:
    """Run the block at ``n`` torch intra-op threads, then restore the caller's count (a no-op
    when it already is ``n``)."""
    old = torch.get_num_threads()
    if old == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)
