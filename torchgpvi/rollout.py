"""The one episode loop: run a policy in a Gymnasium environment, optionally feeding a learner.

Training (:func:`torchgpvi.training.train`), the evaluation runs (:mod:`torchgpvi.evaluation`),
the blimp flights (:mod:`torchgpvi.experiments.blimp`), the benchmarks and the tests all step
their environments through :func:`rollout`; what differs between them is the policy, the learner,
the reset options and what a per-step hook records.

A policy is any callable ``policy(state (d,)) -> action (da,)`` (e.g. ``agent.act`` for
epsilon-greedy actions, :func:`greedy` for greedy ones, a
:class:`~torchgpvi.baselines.dp.DPPolicy`); if it has a ``reset()`` method it is called before the
environment is reset. A learner is anything with ``observe(state, action, next_state)`` (the
agent); it sees every transition.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError

__all__ = [
    "Actor",
    "Learner",
    "Policy",
    "Step",
    "Trajectory",
    "greedy",
    "rollout",
]

Policy = Callable[[np.ndarray], np.ndarray]
"""``policy(state) -> action``; an optional ``reset()`` method is called before each roll-out."""

ObsToState = Callable[[np.ndarray], np.ndarray]


class Learner(Protocol):
    """What :func:`rollout` feeds: ``observe(s, a, s1)`` for every transition, and
    ``observe(s, a, s1, constrained=True)`` for one whose step's ``info["constrained"]`` the env
    set (a bound of the state, not the free dynamics, decided it: the agent keeps it out of
    GP^d); and ``reward=r``, the step's reward, to a learner whose ``learns_reward`` is true
    (an agent with a learned reward, :mod:`torchgpvi.learned_reward`)."""

    def observe(self, state: Any, action: Any, next_state: Any, **kw: Any) -> Any: ...


class Actor(Protocol):
    """What :func:`greedy` needs: ``act(state, explore)`` (the agent)."""

    def act(self, state: Any, explore: bool = True) -> np.ndarray: ...


def greedy(agent: Actor) -> Policy:
    """The agent's greedy policy ``s -> agent.act(s, explore=False)``."""
    return lambda s: agent.act(s, explore=False)


@dataclass(frozen=True)
class Step:
    """One transition, as :func:`rollout` hands it to its ``on_step`` hook.

    Attributes:
        t: 0-based index of the step in the roll-out.
        state: ``d`` state the policy acted on.
        action: ``da`` action passed to ``env.step``.
        reward: the environment's reward.
        next_state: ``d`` state after the step.
        info: the environment's ``info`` before the step (from the reset or the previous step).
        next_info: the ``info`` returned by this step.
        learned: what ``learner.observe`` returned (``None`` without a learner).
        ms: wall time of the policy, the environment step and ``observe`` (ms).
    """

    t: int
    state: np.ndarray
    action: np.ndarray
    reward: float
    next_state: np.ndarray
    info: Mapping[str, Any]
    next_info: Mapping[str, Any]
    learned: Any
    ms: float


def _frozen(a: Any) -> np.ndarray:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Trajectory:
    """One roll-out of ``T`` steps (arrays are read-only, float64).

    Attributes:
        states: ``(T+1) x d`` states ``s_0 .. s_T`` (``s_0`` from the reset).
        actions: ``T x da`` actions as passed to ``env.step``.
        rewards: ``T`` rewards ``r_0 .. r_{T-1}``.
        step_ms: ``T`` wall times (ms) of choosing the action, stepping and learning.
        infos: ``T+1`` ``info`` dicts: the reset's, then each step's.
        learned: ``T`` return values of ``learner.observe`` (empty without a learner).
        terminated, truncated: how the last step ended.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    step_ms: np.ndarray
    infos: tuple[Mapping[str, Any], ...]
    learned: tuple[Any, ...]
    terminated: bool
    truncated: bool

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def episode_return(self) -> float:
        """Undiscounted sum of the rewards, accumulated in step order."""
        total = 0.0
        for r in self.rewards.tolist():
            total += r
        return total


def rollout(
    env: gym.Env,
    policy: Policy,
    *,
    learner: Learner | None = None,
    max_steps: int | None = None,
    seed: int | None = None,
    options: Mapping[str, Any] | None = None,
    continuous: bool = False,
    obs_to_state: ObsToState | None = None,
    timer: Callable[[], float] = time.perf_counter,
    on_step: Callable[[Step], None] | None = None,
) -> Trajectory:
    """Run one episode of ``policy`` in ``env``; with a ``learner`` it observes every transition.

    Args:
        env: a Gymnasium environment with ``Box`` spaces, used as given (with its noise); it is
            reset here with ``seed`` and ``options``.
        policy: ``state -> action``; its ``reset()`` (if any) is called first.
        learner: ``learner.observe(s, a, s1)`` is called after each step (e.g. the agent).
        max_steps: at most this many steps (``None``: until the episode ends).
        seed: passed to ``env.reset``.
        options: passed to ``env.reset`` (e.g. ``{"state": [-pi, 0]}``).
        continuous: ignore ``terminated``/``truncated`` and run exactly ``max_steps`` steps (one
            continuous run, as the blimp flies).
        obs_to_state: observation -> state, where they differ (e.g. Gymnasium's ``Pendulum-v1``
            observes ``(cos, sin, omega)``); default: the observation as float64.
        timer: the clock of ``step_ms`` (seconds); e.g. one that synchronises CUDA first.
        on_step: called with each :class:`Step` right after it (logging, progress bars).

    Returns:
        The :class:`Trajectory`.

    Raises:
        InputValidationError: naming ``max_steps`` (``continuous`` needs it).
    """
    if max_steps is not None:
        max_steps = check_int(max_steps, "max_steps", minimum=1)
    elif continuous:
        raise InputValidationError("max_steps: a continuous roll-out needs a step count")
    to_state = obs_to_state or (lambda o: np.asarray(o, dtype=np.float64))
    shape = env.action_space.shape
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    obs, info = env.reset(seed=seed, options=dict(options) if options is not None else None)
    s = to_state(obs)
    states, actions, rewards, times, infos, learned = [s], [], [], [], [info], []
    terminated = truncated = False
    t = 0
    while max_steps is None or t < max_steps:
        t0 = timer()
        a = np.asarray(policy(s), dtype=np.float64)
        if shape is not None:
            a = a.reshape(shape)
        obs, r, terminated, truncated, info1 = env.step(a)
        s1 = to_state(obs)
        if learner is None:
            out = None
        else:
            kw: dict[str, Any] = {}
            if info1.get("constrained", False):  # a bound decided the step (env's info)
                kw["constrained"] = True
            if getattr(learner, "learns_reward", False):  # GP^r learns the env's reward
                kw["reward"] = float(r)
            out = learner.observe(s, a, s1, **kw)
        ms = 1e3 * (timer() - t0)
        states.append(s1)
        actions.append(a)
        rewards.append(float(r))
        times.append(ms)
        infos.append(info1)
        if learner is not None:
            learned.append(out)
        if on_step is not None:
            on_step(Step(t, s, a, float(r), s1, info, info1, out, ms))
        s, info = s1, info1
        t += 1
        if (terminated or truncated) and not continuous:
            break
    return Trajectory(
        states=_frozen(np.stack(states)),
        actions=_frozen(np.stack(actions).reshape(len(actions), -1)),
        rewards=_frozen(rewards),
        step_ms=_frozen(times),
        infos=tuple(infos),
        learned=tuple(learned),
        terminated=bool(terminated),
        truncated=bool(truncated),
    )
