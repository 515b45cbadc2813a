"""Evaluation runs of the paper: greedy, noise-free roll-outs and their error measures.

* Pendulum (Sec. VII-A, Fig. 1): one run of 50 steps from ``[-pi, 0]`` without noise; the error
  is ``sum_{t=0}^{49} phi_t^2`` over the visited states ``s_0 .. s_49`` (the start state counts,
  contributing ``pi^2``). The paper's DP optimum is 111.9.
* Blimp (Sec. VII-B): one run from rest at a given altitude; the error is the steady-state mean
  ``|d| = |h* - h|`` over the last quarter of the run.

A policy is any callable ``policy(observation (2,)) -> action (1,)``. If it has a ``reset()``
method (e.g. the time-dependent :class:`~torchgpvi.baselines.dp.DPPolicy`), it is called before
the first step of each roll-out. The runs are :func:`~torchgpvi.rollout.rollout` calls in a fresh,
noise-free copy of the environment. :data:`PENDULUM_OPTIMUM` is the optimal pendulum error and
:func:`pendulum_evaluator` the evaluation :func:`~torchgpvi.training.train` runs after each
episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from torchgpvi._validation import check_in_range, check_int
from torchgpvi.envs.blimp import Blimp
from torchgpvi.envs.pendulum import START_STATE, PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.rollout import Actor, Policy, Trajectory, greedy, rollout

__all__ = [
    "PENDULUM_OPTIMUM",
    "EvalResult",
    "Policy",
    "evaluate_blimp",
    "evaluate_pendulum",
    "greedy",
    "pendulum_evaluator",
]

PENDULUM_OPTIMUM = 112.353
"""Pendulum evaluation error of the optimal policy: finite-horizon DP on the true model, converged
in the grid (``benchmarks/dp_convergence.py``; 112.3529 after trajectory optimisation). The paper
prints 111.9."""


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


def _evaluate(
    policy: Policy, env: gym.Env, steps: int, start: np.ndarray
) -> tuple[Trajectory, np.ndarray]:
    run = rollout(env, policy, max_steps=steps, options={"state": start})
    return run, run.states[:-1]


def _result(error: float, run: Trajectory, states: np.ndarray) -> EvalResult:
    return EvalResult(
        error=error,
        states=states,
        actions=run.actions,
        rewards=run.rewards,
        final_state=run.states[-1],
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
    run, states = _evaluate(policy, run_env, steps, np.asarray(START_STATE, dtype=np.float64))
    return _result(float(np.sum(states[:, 0] ** 2)), run, states)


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
    run, states = _evaluate(policy, run_env, steps, start)
    tail = states[-((steps + 3) // 4) :, 0]
    return _result(float(np.mean(np.abs(tail))), run, states)


def pendulum_evaluator(agent: Actor) -> tuple[float, np.ndarray]:
    """The pendulum evaluation of ``agent``'s greedy policy, as :func:`~torchgpvi.training.train`
    takes it: ``(error, states 50 x 2)`` of :func:`evaluate_pendulum`."""
    res = evaluate_pendulum(greedy(agent))
    return res.error, res.states
