"""One continuous blimp flight (:func:`fly`): a :func:`~torchgpvi.rollout.rollout` that ignores the
episode end, recorded on the true state, with per-step logging (Fig. 3 and Fig. 4)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchgpvi._validation import check_in_range, check_int
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs.blimp import Blimp
from torchgpvi.errors import InputValidationError
from torchgpvi.logging import Logger, NullLogger
from torchgpvi.rollout import Step, greedy, rollout

__all__ = ["Flight", "fly"]

Policy = Callable[[np.ndarray], np.ndarray]


def _frozen(a: Any, dtype: Any = np.float64) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Flight:
    """One continuous blimp flight of ``T`` control steps (read-only arrays).

    Attributes:
        time: ``T`` simulated time (s) at the start of each step (``0, dt, 2 dt, ...``).
        altitude: ``T`` true altitude ``h`` (m) before each step.
        velocity: ``T`` true vertical velocity (m/s) before each step.
        observations: ``T x 2`` noisy ``(d, v)`` the controller acted on.
        actions: ``T`` thrust commands in ``[-1, 1]``.
        extra_mass: ``T`` mass (kg) added to the blimp during each step.
        n_dynamics: ``T`` GP^d support size after each step (0 for a fixed policy).
        n_value: ``T`` GP^v support size after each step (0 for a fixed policy).
        step_ms: ``T`` wall time (ms) of choosing the action and learning from the transition.
        goal_altitude: ``h*`` (m).
    """

    time: np.ndarray
    altitude: np.ndarray
    velocity: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    extra_mass: np.ndarray
    n_dynamics: np.ndarray
    n_value: np.ndarray
    step_ms: np.ndarray
    goal_altitude: float

    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def d(self) -> np.ndarray:
        """``T`` true distance to the goal ``h* - h`` (m)."""
        return self.goal_altitude - self.altitude


def fly(
    env: Blimp,
    steps: int,
    *,
    agent: OnlineValueIteration | None = None,
    policy: Policy | None = None,
    learn: bool = True,
    explore: bool = True,
    seed: int | None = None,
    start_h: float | None = None,
    logger: Logger | None = None,
    tag: str = "flight",
) -> Flight:
    """Fly ``steps`` control steps in one continuous run (the env's ``truncated`` is ignored).

    Exactly one of ``agent`` (epsilon-greedy if ``explore``, learning from every transition if
    ``learn``) and ``policy`` (``observation (2,) -> action (1,)``, its ``reset()`` called first)
    controls the blimp.

    Args:
        env: the blimp (its noise and mass change as configured); it is reset here.
        steps: number of control steps.
        agent: the learning agent.
        policy: a fixed policy (e.g. a :class:`~torchgpvi.baselines.dp.DPPolicy`).
        learn: agent only: pass each transition to ``agent.observe``.
        explore: agent only: epsilon-greedy actions.
        seed: seeds the reset (start altitude unless ``start_h`` is given, and all noise).
        start_h: start altitude (m), at rest; ``None`` draws it from the env's start range.
        logger: receives ``{tag}/altitude_m``, ``{tag}/action``, ``{tag}/abs_d_m`` and, with an
            agent, ``support/dynamics`` and ``support/value`` every step (``dump(t)``).
        tag: namespace of the logged scalars.

    Returns:
        The :class:`Flight`.

    Raises:
        InputValidationError: for bad arguments (naming them).
    """
    if not isinstance(env.unwrapped, Blimp):
        raise InputValidationError(f"env: expected a Blimp, got {type(env.unwrapped).__name__}")
    steps = check_int(steps, "steps", minimum=1)
    if (agent is None) == (policy is None):
        raise InputValidationError("agent/policy: give exactly one of them")
    base: Blimp = env.unwrapped
    options = None
    if start_h is not None:
        options = {"h": check_in_range(start_h, "start_h", 0.0, base.params.ceiling)}
    lg = logger if logger is not None else NullLogger()
    goal = float(base.params.goal_altitude)
    sizes: list[tuple[int, int]] = []

    def on_step(step: Step) -> None:
        h = float(step.info["true_state"][0])
        sizes.append((len(agent.dynamics), len(agent.value)) if agent is not None else (0, 0))
        lg.record(f"{tag}/altitude_m", h)
        lg.record(f"{tag}/abs_d_m", abs(goal - h))
        lg.record(f"{tag}/action", float(step.action[0]))
        if agent is not None:
            lg.record("support/dynamics", sizes[-1][0])
            lg.record("support/value", sizes[-1][1])
        lg.dump(step.t)

    if agent is not None:
        policy = agent.act if explore else greedy(agent)
    run = rollout(
        env,
        policy,  # type: ignore[arg-type]
        learner=agent if agent is not None and learn else None,
        max_steps=steps,
        seed=seed,
        options=options,
        continuous=True,
        on_step=on_step,
    )
    before, after = run.infos[:-1], run.infos[1:]
    return Flight(
        time=_frozen([i["time"] for i in before]),
        altitude=_frozen([i["true_state"][0] for i in before]),
        velocity=_frozen([i["true_state"][1] for i in before]),
        observations=run.states[:-1],
        actions=run.actions[:, 0],
        extra_mass=_frozen([i["extra_mass"] for i in after]),
        n_dynamics=_frozen([n for n, _ in sizes], np.int64),
        n_value=_frozen([n for _, n in sizes], np.int64),
        step_ms=run.step_ms,
        goal_altitude=goal,
    )
