"""Detecting a change of the dynamics from GP^d's standardised residuals.

Before the agent learns a transition ``(s, a, s')``, GP^d predicts the state change with mean
``mu`` and variance ``var`` (noise included); the standardised residual of output ``k`` is

    z_k = (delta_k - mu_k) / sqrt(var_k),        delta = s' - s (angles wrapped),

about ``N(0, 1)`` while the model is right. A two-sided CUSUM (Page 1954) per output,

    S+_k <- max(0, S+_k + z_k - drift),      S-_k <- max(0, S-_k - z_k - drift),

raises an alarm when any statistic exceeds ``threshold`` and restarts from 0. For i.i.d.
``N(0, 1)`` residuals one one-sided statistic's mean run length to a false alarm is about
``(exp(2 k b) - 2 k b - 1) / (2 k^2)`` with ``k = drift``, ``b = threshold + 1.166``
(Siegmund's approximation; 938 steps at the defaults' ``k = 0.5``, ``h = 5``); the tests check
the implementation against it.

:class:`ResidualCusum` is the statistic; :class:`ChangeMonitor` wraps an agent as a rollout
learner: it scores each transition with the agent's GP^d, updates the CUSUM, logs
``change/cusum`` and ``change/alarm`` (TensorBoard through the agent's logger) and applies the
round policy when an alarm fires: ``"pause"`` stops GP^d's and GP^v's hyperparameter rounds for
``pause_transitions`` transitions (until post-change data dominate the support sets; rounds on
mixed data hurt in the issue's measurements), ``"none"`` leaves them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError

__all__ = ["ChangeMonitor", "CusumConfig", "ResidualCusum", "siegmund_run_length"]


def siegmund_run_length(drift: float, threshold: float) -> float:
    """Siegmund's approximation of a one-sided CUSUM's mean run length on i.i.d. ``N(0, 1)``
    data (no change): ``(exp(2 k b) - 2 k b - 1) / (2 k^2)``, ``b = h + 1.166``."""
    b = threshold + 1.166
    x = 2.0 * drift * b
    return (math.exp(x) - x - 1.0) / (2.0 * drift**2)


@dataclass(frozen=True)
class CusumConfig:
    """The change detector's settings.

    Attributes:
        drift: ``k``, the allowance per step in standard deviations (> 0).
        threshold: ``h``, the alarm level (> 0).
        warmup: transitions (counted by the monitor) before the statistic runs: while GP^d is
            still learning its residuals are not ``N(0, 1)``.
        policy: what an alarm does to the hyperparameter rounds: ``"pause"`` or ``"none"``.
        pause_transitions: how long ``"pause"`` stops them (transitions).
    """

    drift: float = 0.5
    threshold: float = 5.0
    warmup: int = 0
    policy: Literal["pause", "none"] = "pause"
    pause_transitions: int = 60

    def __post_init__(self) -> None:
        V.check_positive(self.drift, "drift")
        V.check_positive(self.threshold, "threshold")
        V.check_int(self.warmup, "warmup", minimum=0)
        if self.policy not in ("pause", "none"):
            raise InputValidationError(f"policy: expected 'pause' or 'none', got {self.policy!r}")
        V.check_int(self.pause_transitions, "pause_transitions", minimum=0)


@dataclass
class ResidualCusum:
    """Two-sided CUSUM per output on standardised residuals (see the module docs).

    Args:
        outputs: the number of residuals per step.
        drift, threshold: ``k`` and ``h``.
    """

    outputs: int
    drift: float = 0.5
    threshold: float = 5.0
    upper: np.ndarray = field(init=False)
    lower: np.ndarray = field(init=False)
    alarms: list[int] = field(init=False, default_factory=list)
    steps: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        V.check_int(self.outputs, "outputs", minimum=1)
        V.check_positive(self.drift, "drift")
        V.check_positive(self.threshold, "threshold")
        self.reset()

    def reset(self) -> None:
        """Restart both statistics from 0 (the alarm list stays)."""
        self.upper = np.zeros(self.outputs)
        self.lower = np.zeros(self.outputs)

    @property
    def statistic(self) -> float:
        """The largest of the ``2 x outputs`` statistics now."""
        return float(max(self.upper.max(), self.lower.max()))

    def update(self, z: np.ndarray) -> bool:
        """One step with residuals ``z`` (``outputs``); returns whether an alarm fired (the
        statistics then restart from 0)."""
        z = np.asarray(z, dtype=np.float64).reshape(self.outputs)
        if not np.isfinite(z).all():
            raise InputValidationError(f"z: expected finite residuals, got {z.tolist()}")
        self.steps += 1
        self.upper = np.maximum(0.0, self.upper + z - self.drift)
        self.lower = np.maximum(0.0, self.lower - z - self.drift)
        if self.statistic > self.threshold:
            self.alarms.append(self.steps)
            self.reset()
            return True
        return False


class ChangeMonitor:
    """A rollout learner around an agent: scores every transition with the agent's GP^d
    before the agent learns it, runs the CUSUM, logs it and applies the round policy.

    Args:
        agent: an :class:`~torchgpvi.OnlineValueIteration`; with the ``"pause"`` policy one
            that learns in process (a learner process runs its own rounds).
        config: the detector's settings.

    Attributes:
        cusum: the :class:`ResidualCusum`.
        alarm_steps: the monitor's transition counts (1-based) at which alarms fired.
        residuals: every transition's ``z`` (``T x d`` after ``T`` transitions; empty rows of
            NaN during the warm-up).
    """

    def __init__(self, agent: Any, config: CusumConfig | None = None) -> None:
        self.agent = agent
        self.config = config if config is not None else CusumConfig()
        if self.config.policy == "pause" and agent.learner.background:
            raise InputValidationError(
                "agent: the 'pause' policy pauses in-process rounds; a learner process runs its "
                "own (build the agent with background=False, or use policy='none')"
            )
        d = agent.config.state_dim
        self.cusum = ResidualCusum(d, self.config.drift, self.config.threshold)
        self.alarm_steps: list[int] = []
        self.residuals: list[np.ndarray] = []
        self.num_steps = 0

    def residual(self, state: Any, action: Any, next_state: Any) -> np.ndarray:
        """``z`` of one transition under the agent's current GP^d (``d``)."""
        agent = self.agent
        s, a, _ = agent.check_transition(state, action, next_state)
        target = agent.state_change(state, next_state)
        if len(agent.dynamics) == 0:
            return np.full(agent.config.state_dim, np.nan)
        with torch.no_grad():
            mu, var = agent.dynamics.predict(torch.cat([s, a]).unsqueeze(0), include_noise=True)
        z = (target - mu[0]) / var[0].clamp_min(1e-300).sqrt()
        return z.cpu().numpy()

    @property
    def learns_reward(self) -> bool:
        """The agent's: ``rollout`` then passes each step's reward on (a learned reward)."""
        return bool(getattr(self.agent, "learns_reward", False))

    def observe(
        self,
        state: Any,
        action: Any,
        next_state: Any,
        *,
        constrained: bool = False,
        reward: float | None = None,
    ) -> Any:
        """Score, update, log, then ``agent.observe`` (a ``constrained`` transition that GP^d
        excludes is not scored either: the bound, not the dynamics GP^d models, decided it;
        ``reward``: passed on, for an agent that learns it)."""
        self.num_steps += 1
        z = np.full(self.agent.config.state_dim, np.nan)
        alarm = False
        skip = constrained and self.agent.config.dynamics.constrained == "exclude"
        if self.num_steps > self.config.warmup and not skip:
            z = self.residual(state, action, next_state)
            if np.isfinite(z).all():
                alarm = self.cusum.update(z)
        self.residuals.append(z)
        lg = self.agent.logger
        lg.record("change/cusum", self.cusum.statistic)
        lg.record("change/alarm", float(alarm))
        if alarm:
            self.alarm_steps.append(self.num_steps)
            if self.config.policy == "pause":
                hyper = self.agent.hyper
                hyper.pause_until(self.agent.num_steps + self.config.pause_transitions)
        return self.agent.observe(state, action, next_state, constrained=constrained, reward=reward)
