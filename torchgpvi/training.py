"""Algorithm 1 over episodes: learn online in a Gymnasium environment, evaluate, log.

Every episode is one :func:`~torchgpvi.rollout.rollout` with the agent as its learner. Works with
any environment whose observation and action spaces are ``Box``es. Where the observation is not
the state (e.g. Gymnasium's ``Pendulum-v1`` observes ``(cos, sin, omega)``), pass
``obs_to_state`` mapping an observation to the agent's state vector (or wrap the env with an
observation wrapper of :mod:`torchgpvi.wrappers`).

Logged scalars are written at ``global_step`` = environment steps so far: each episode's scalars
at the step the episode ended, so curves line up with step-based ones (Stable-Baselines3's,
CleanRL's). The models' tags are named after the env's coordinates where it has
``state_names`` / ``action_names`` (:func:`torchgpvi.logging.log_models`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.logging import Logger, NullLogger, log_models
from torchgpvi.realtime import run_realtime
from torchgpvi.rollout import ObsToState, rollout
from torchgpvi.wrappers import env_attr

__all__ = ["EpisodeRecord", "train"]

Evaluator = Callable[[OnlineValueIteration], tuple[float, np.ndarray]]


@dataclass
class EpisodeRecord:
    """One learning episode and its evaluation.

    Attributes:
        episode: 1-based index.
        steps: transitions observed in this episode.
        total_steps: environment steps since the start of training, this episode's included
            (the TensorBoard ``global_step`` of its scalars).
        episode_return: undiscounted sum of the environment's rewards.
        eval_error: the evaluator's error (``nan`` without one).
        n_dynamics, n_value: support-set sizes after the episode.
        mean_step_ms, max_step_ms: wall time of ``act`` + ``observe``.
        eval_states: the evaluation trajectory (``T x d``), if any.
        realtime: the episode's :meth:`~torchgpvi.realtime.RealtimeEpisode.summary` when it
            ran on the wall clock (``hz``), else ``None``.
        dropped: transitions the learner lost so far (only a dead process learner with more
            than ``learner.max_backlog`` waiting loses any; ``learner_stats.dropped``).
    """

    episode: int
    steps: int
    episode_return: float
    eval_error: float
    n_dynamics: int
    n_value: int
    mean_step_ms: float
    max_step_ms: float
    total_steps: int = 0
    eval_states: np.ndarray | None = field(default=None, repr=False)
    realtime: dict[str, float] | None = None
    dropped: int = 0

    def as_dict(self) -> dict[str, float | int]:
        return {
            "episode": self.episode,
            "steps": self.steps,
            "total_steps": self.total_steps,
            "eval_error": self.eval_error,
            "return": self.episode_return,
            "n_dynamics": self.n_dynamics,
            "n_value": self.n_value,
            "mean_step_ms": self.mean_step_ms,
            "max_step_ms": self.max_step_ms,
            "dropped": self.dropped,
            **({"realtime": self.realtime} if self.realtime is not None else {}),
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
    hz: float | None = None,
) -> list[EpisodeRecord]:
    """Algorithm 1 over ``episodes`` episodes, evaluating after each.

    Args:
        env: a Gymnasium environment with ``Box`` spaces.
        agent: the learner.
        episodes: number of learning episodes.
        evaluate: ``evaluate(agent) -> (error, states)``, run after each episode (greedy).
        obs_to_state: observation -> state, if they differ.
        seed: seeds the environment's first reset.
        logger: receives ``charts/*``, ``support/*``, ``hyper/*`` and ``time/*`` each episode, at
            ``global_step`` = the environment steps so far.
        on_episode: called with each :class:`EpisodeRecord`.
        on_step: called after each step with the 1-based step index in the episode (progress
            bars).
        hz: run each episode on the wall clock at ``hz`` ticks per second
            (:func:`~torchgpvi.realtime.run_realtime`; ``realtime/*`` scalars: act and observe
            latencies, missed deadlines, sweeps per step, value age); ``None``: as fast as
            possible. Before each evaluation a background learner is waited for
            (``wait_learning``: the environment is being reset then).

    Returns:
        One record per episode.
    """
    logger = logger or agent.logger or NullLogger()
    agent_logger, agent.logger = agent.logger, logger  # per-step tags go to the same place
    try:
        return _train(
            env, agent, episodes, evaluate, obs_to_state, seed, logger, on_episode, on_step, hz
        )
    finally:
        agent.logger = agent_logger


def _train(env, agent, episodes, evaluate, obs_to_state, seed, logger, on_episode, on_step, hz):
    records = []
    total = 0
    state_names = env_attr(env, "state_names", getattr(agent, "state_names", None))
    action_names = env_attr(env, "action_names")
    if state_names is not None and len(state_names) != agent.config.state_dim:
        state_names = None  # the observation is not the state (obs_to_state)
    if action_names is not None and len(action_names) != agent.config.action_dim:
        action_names = None
    for ep in range(1, episodes + 1):
        hook = None if on_step is None else (lambda step: on_step(step.t + 1))
        first = seed if ep == 1 else None
        rt = None
        if hz is None:
            traj = rollout(
                env, agent.act, learner=agent, seed=first, obs_to_state=obs_to_state, on_step=hook
            )
        else:
            res = run_realtime(env, agent, hz, seed=first, obs_to_state=obs_to_state, on_step=hook)
            traj, rt = res.trajectory, res.summary()
            for k, v in rt.items():
                logger.record(f"realtime/{k}", v)
        agent.wait_learning()
        ret, times = traj.episode_return, traj.step_ms
        total += len(traj)
        err, states = evaluate(agent) if evaluate is not None else (math.nan, None)
        rec = EpisodeRecord(
            episode=ep,
            steps=len(traj),
            total_steps=total,
            episode_return=ret,
            eval_error=float(err),
            n_dynamics=len(agent.dynamics),
            n_value=len(agent.value),
            mean_step_ms=float(np.mean(times)) if len(times) else math.nan,
            max_step_ms=float(np.max(times)) if len(times) else math.nan,
            eval_states=states,
            realtime=rt,
            dropped=agent.learner_stats.dropped,
        )
        records.append(rec)
        logger.record("charts/episode_return", ret)
        if evaluate is not None:
            logger.record("charts/eval_error", rec.eval_error)
        logger.record("time/mean_step_ms", rec.mean_step_ms)
        logger.record("time/max_step_ms", rec.max_step_ms)
        logger.record("charts/episode", ep)
        logger.record("learner/dropped", rec.dropped)
        log_models(agent, logger, state_names, action_names)
        logger.dump(total)
        if on_episode is not None:
            on_episode(rec)
    return records
