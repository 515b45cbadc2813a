"""Episode loops: run an agent online in a Gymnasium environment, evaluate it, log it.

Works with any environment whose observation and action spaces are ``Box``es. Where the
observation is not the state (e.g. Gymnasium's ``Pendulum-v1`` observes ``(cos, sin, omega)``),
pass ``obs_to_state`` mapping an observation to the agent's state vector.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.logging import Logger, NullLogger

__all__ = ["EpisodeRecord", "run_episode", "train", "pendulum_value_points"]

ObsToState = Callable[[np.ndarray], np.ndarray]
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


def run_episode(
    env: gym.Env,
    agent: OnlineValueIteration,
    *,
    learn: bool = True,
    explore: bool = True,
    obs_to_state: ObsToState | None = None,
    seed: int | None = None,
    max_steps: int | None = None,
    on_step: Callable[[int], None] | None = None,
) -> tuple[float, list[float], np.ndarray]:
    """Run one episode; with ``learn`` every transition goes through ``agent.observe``.

    Returns:
        ``(return, step times in ms, states T+1 x d)``.
    """
    to_state = obs_to_state or (lambda o: np.asarray(o, dtype=np.float64))
    obs, _ = env.reset(seed=seed)
    s = to_state(obs)
    states = [s]
    total = 0.0
    times = []
    t = 0
    while max_steps is None or t < max_steps:
        t0 = time.perf_counter()
        a = agent.act(s, explore=explore)
        obs, r, terminated, truncated, _ = env.step(a)
        s1 = to_state(obs)
        if learn:
            agent.observe(s, a, s1)
        times.append(1e3 * (time.perf_counter() - t0))
        total += float(r)
        s = s1
        states.append(s)
        t += 1
        if on_step is not None:
            on_step(t)
        if terminated or truncated:
            break
    return total, times, np.stack(states)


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
        ret, times, _ = run_episode(
            env, agent, obs_to_state=obs_to_state, seed=seed if ep == 1 else None, on_step=on_step
        )
        err, states = evaluate(agent) if evaluate is not None else (math.nan, None)
        rec = EpisodeRecord(
            episode=ep,
            steps=len(times),
            episode_return=ret,
            eval_error=float(err),
            n_dynamics=len(agent.dynamics),
            n_value=len(agent.value),
            mean_step_ms=float(np.mean(times)) if times else math.nan,
            max_step_ms=float(np.max(times)) if times else math.nan,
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


def pendulum_value_points(n: int, rng: np.random.Generator, max_speed: float = 6.0) -> np.ndarray:
    """``n x 2`` states uniform in the pendulum's operating range ``[-pi, pi) x [-v, v]``."""
    return np.stack(
        [rng.uniform(-math.pi, math.pi, n), rng.uniform(-max_speed, max_speed, n)], axis=-1
    )
