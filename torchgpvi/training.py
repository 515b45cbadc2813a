"""Algorithm 1 over episodes: learn online in a Gymnasium environment, evaluate, log.

Every episode is one :func:`~torchgpvi.rollout.rollout` with the agent as its learner. Works with
any environment whose observation and action spaces are ``Box``es. Where the observation is not
the state (e.g. Gymnasium's ``Pendulum-v1`` observes ``(cos, sin, omega)``), pass
``obs_to_state`` mapping an observation to the agent's state vector.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.logging import Logger, NullLogger
from torchgpvi.rollout import ObsToState, rollout

__all__ = ["EpisodeRecord", "train"]

Evaluator = Callable[[OnlineValueIteration], tuple[float, np.ndarray]]


@dataclass
class EpisodeRecord:
    """One learning episode and its evaluation.

    Attributes:
        episode: 1-based index.
        steps: transitions observed.
        episode_return: undiscounted sum of the environment's rewards.
        eval_error: the evaluator's error (``nan`` without one).
        n_dynamics, n_value: support-set sizes after the episode.
        mean_step_ms, max_step_ms: wall time of ``act`` + ``observe``.
        eval_states: the evaluation trajectory (``T x d``), if any.
    """

    episode: int
    steps: int
    episode_return: float
    eval_error: float
    n_dynamics: int
    n_value: int
    mean_step_ms: float
    max_step_ms: float
    eval_states: np.ndarray | None = field(default=None, repr=False)

    def as_dict(self) -> dict[str, float | int]:
        return {
            "episode": self.episode,
            "eval_error": self.eval_error,
            "return": self.episode_return,
            "n_dynamics": self.n_dynamics,
            "n_value": self.n_value,
            "mean_step_ms": self.mean_step_ms,
            "max_step_ms": self.max_step_ms,
        }


def train(
    env: gym.Env,
    agent: OnlineValueIteration,
    episodes: int,
    *,
    evaluate: Evaluator | None = None,
    obs_to_state: ObsToState | None = None,
    seed: int | None = None,
    logger: Logger | None = None,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> list[EpisodeRecord]:
    """Algorithm 1 over ``episodes`` episodes, evaluating after each.

    Args:
        env: a Gymnasium environment with ``Box`` spaces.
        agent: the learner.
        episodes: number of learning episodes.
        evaluate: ``evaluate(agent) -> (error, states)``, run after each episode (greedy).
        obs_to_state: observation -> state, if they differ.
        seed: seeds the environment's first reset.
        logger: receives ``charts/*``, ``support/*``, ``hyper/*`` and ``time/*`` each episode.
        on_episode: called with each :class:`EpisodeRecord`.
        on_step: called after each step with the step index in the episode (progress bars).

    Returns:
        One record per episode.
    """
    logger = logger or agent.logger or NullLogger()
    agent_logger, agent.logger = agent.logger, logger  # per-step tags go to the same place
    try:
        return _train(
            env, agent, episodes, evaluate, obs_to_state, seed, logger, on_episode, on_step
        )
    finally:
        agent.logger = agent_logger


def _train(env, agent, episodes, evaluate, obs_to_state, seed, logger, on_episode, on_step):
    records = []
    for ep in range(1, episodes + 1):
        traj = rollout(
            env,
            agent.act,
            learner=agent,
            seed=seed if ep == 1 else None,
            obs_to_state=obs_to_state,
            on_step=None if on_step is None else (lambda step: on_step(step.t + 1)),
        )
        ret, times = traj.episode_return, traj.step_ms
        err, states = evaluate(agent) if evaluate is not None else (math.nan, None)
        rec = EpisodeRecord(
            episode=ep,
            steps=len(traj),
            episode_return=ret,
            eval_error=float(err),
            n_dynamics=len(agent.dynamics),
            n_value=len(agent.value),
            mean_step_ms=float(np.mean(times)) if len(times) else math.nan,
            max_step_ms=float(np.max(times)) if len(times) else math.nan,
            eval_states=states,
        )
        records.append(rec)
        logger.record("charts/episode_return", ret)
        if evaluate is not None:
            logger.record("charts/eval_error", rec.eval_error)
        logger.record("time/mean_step_ms", rec.mean_step_ms)
        logger.record("time/max_step_ms", rec.max_step_ms)
        agent.log_models()
        logger.dump(ep)
        if on_episode is not None:
            on_episode(rec)
    return records
