"""Evaluation runs of the paper: greedy, noise-free roll-outs and their error measures.

* Pendulum (Sec. VII-A, Fig. 1): one run of 50 steps from ``[-pi, 0]`` without noise; the error
  is ``sum_{t=0}^{49} phi_t^2`` over the visited states ``s_0 .. s_49`` (the start state counts,
  contributing ``pi^2``). The paper's DP optimum is 111.9.
* Blimp (Sec. VII-B): one run from rest at a given altitude; the error is the steady-state mean
  ``|d| = |h* - h|`` over the last quarter of the run.

A policy is any callable ``policy(observation (2,)) -> action (1,)``. If it has a ``reset()``
method (e.g. the time-dependent :class:`~torchgpvi.baselines.dp.DPPolicy`), it is called before
the first step of each roll-out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from torchgpvi._validation import check_in_range, check_int
from torchgpvi.envs.blimp import Blimp
from torchgpvi.envs.pendulum import START_STATE, PaperPendulum
from torchgpvi.errors import InputValidationError

__all__ = ["Policy", "Rollout", "EvalResult", "rollout", "evaluate_pendulum", "evaluate_blimp"]

Policy = Callable[[np.ndarray], np.ndarray]
"""``policy(observation) -> action``; an optional ``reset()`` method is called per roll-out."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Rollout:
    """One roll-out (arrays are read-only).

    Attributes:
        states: ``T x obs_dim`` observations ``s_0 .. s_{T-1}`` the policy acted on.
        actions: ``T x act_dim`` actions as passed to ``env.step``.
        rewards: ``T`` rewards ``r_0 .. r_{T-1}``.
        final_state: ``obs_dim`` observation ``s_T`` after the last step.
        true_states: ``T x 2`` ``info["true_state"]`` before each step where the environment
            reports one (the blimp's ``(h, v)``), else ``None``.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    final_state: np.ndarray
    true_states: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.rewards.shape[0])


@dataclass(frozen=True)
class EvalResult:
    """An evaluation run and its error (arrays are read-only).

    Attributes:
        error: the error measure of the evaluation (see the evaluating function).
        states: ``steps x 2`` states ``s_0 .. s_{steps-1}``.
        actions: ``steps x 1`` actions ``a_0 .. a_{steps-1}``.
        rewards: ``steps`` rewards.
        final_state: ``2`` state ``s_steps``.
    """

    error: float
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    final_state: np.ndarray


def rollout(
    policy: Policy,
    env: gym.Env,
    steps: int,
    start_state: np.ndarray | None = None,
    *,
    seed: int | None = None,
) -> Rollout:
    """Run ``policy`` in ``env`` for up to ``steps`` steps (fewer if the episode ends).

    Args:
        policy: ``observation -> action``; its ``reset()`` (if any) is called first.
        env: the environment, used as given (with its noise); it is reset here.
        steps: maximum number of steps.
        start_state: passed as ``options={"state": start_state}`` to ``env.reset``.
        seed: passed to ``env.reset``.

    Returns:
        The :class:`Rollout`; it stops early at ``terminated`` or ``truncated``.
    """
    steps = check_int(steps, "steps", minimum=1)
    options: dict[str, Any] | None = None
    if start_state is not None:
        options = {"state": np.asarray(start_state, dtype=np.float64)}
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    obs, info = env.reset(seed=seed, options=options)
    shape = env.action_space.shape
    states, actions, rewards, true_states = [], [], [], []
    for _ in range(steps):
        action = np.asarray(policy(obs), dtype=np.float64)
        if shape is not None:
            action = action.reshape(shape)
        states.append(np.asarray(obs, dtype=np.float64))
        actions.append(action)
        if "true_state" in info:
            true_states.append(np.asarray(info["true_state"], dtype=np.float64))
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return Rollout(
        states=_frozen(np.stack(states)),
        actions=_frozen(np.stack(actions).reshape(len(actions), -1)),
        rewards=_frozen(np.asarray(rewards)),
        final_state=_frozen(obs),
        true_states=_frozen(np.stack(true_states)) if len(true_states) == len(states) else None,
    )


def evaluate_pendulum(policy: Policy, env: gym.Env | None = None, steps: int = 50) -> EvalResult:
    """The paper's pendulum evaluation run: greedy, noise-free, from ``[-pi, 0]``.

    Args:
        policy: ``observation (2,) -> torque (1,)`` (N m); ``reset()`` is called if present.
        env: a :class:`~torchgpvi.envs.PaperPendulum` (possibly wrapped) whose physical
            parameters are used; the run happens in a fresh noise-free copy, ``env`` is untouched.
            ``None`` uses the paper's parameters.
        steps: number of steps (and of counted states).

    Returns:
        :class:`EvalResult` with ``error = sum_{t=0}^{steps-1} phi_t^2`` (rad^2) over the states
        ``s_0 = [-pi, 0], ..., s_{steps-1}``.
    """
    steps = check_int(steps, "steps", minimum=1)
    if env is None:
        config: dict[str, Any] = {}
    elif isinstance(env.unwrapped, PaperPendulum):
        config = env.unwrapped.config()
    else:
        raise InputValidationError(
            f"env: expected a PaperPendulum, got {type(env.unwrapped).__name__}"
        )
    run_env = PaperPendulum(**{**config, "noise_std": 0.0, "max_steps": steps})
    run = rollout(policy, run_env, steps, start_state=START_STATE)
    return EvalResult(
        error=float(np.sum(run.states[:, 0] ** 2)),
        states=run.states,
        actions=run.actions,
        rewards=run.rewards,
        final_state=run.final_state,
    )


def evaluate_blimp(
    policy: Policy,
    env: gym.Env | None = None,
    steps: int = 240,
    start_h: float = 0.6,
) -> EvalResult:
    """A noise-free blimp run from rest at ``start_h``; error = steady-state mean ``|d|``.

    Args:
        policy: ``observation (d, v) -> thrust command (1,)``; ``reset()`` is called if present.
        env: a :class:`~torchgpvi.envs.Blimp` (possibly wrapped) whose parameters, including a
            configured mass change, are used in a fresh copy without process or sensor noise;
            ``None`` uses the defaults (no mass change).
        steps: number of control steps (240 = 120 s).
        start_h: start altitude (m), at rest.

    Returns:
        :class:`EvalResult` with ``error`` the mean of ``|d_t|`` (m) over the last
        ``ceil(steps / 4)`` states, and ``states`` the ``(d, v)`` trajectory.
    """
    steps = check_int(steps, "steps", minimum=1)
    if env is None:
        config: dict[str, Any] = {}
    elif isinstance(env.unwrapped, Blimp):
        config = env.unwrapped.config()
    else:
        raise InputValidationError(f"env: expected a Blimp, got {type(env.unwrapped).__name__}")
    noise_free = {"process_noise_std": 0.0, "sensor_noise_d": 0.0, "sensor_noise_v": 0.0}
    run_env = Blimp(**{**config, **noise_free, "max_steps": steps})
    check_in_range(start_h, "start_h", 0.0, run_env.params.ceiling)
    start = np.array([run_env.params.goal_altitude - start_h, 0.0])
    run = rollout(policy, run_env, steps, start_state=start)
    tail = run.states[-((steps + 3) // 4) :, 0]
    return EvalResult(
        error=float(np.mean(np.abs(tail))),
        states=run.states,
        actions=run.actions,
        rewards=run.rewards,
        final_state=run.final_state,
    )
