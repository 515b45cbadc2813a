"""Learning curves on Gymnasium's own environments through the SB3-shaped API.

Each task is an env the project does not ship, an observation wrapper from
:mod:`torchgpvi.wrappers`, a torchgpvi reward of the (wrapped) state, and
:meth:`~torchgpvi.OnlineValueIteration.from_env`'s derived defaults plus compute budgets
(support-set capacities, how often hyperparameters train). :func:`run_curve` learns with
``agent.learn`` and evaluates the greedy policy (``agent.predict``) every ``eval_every``
environment steps on fixed evaluation seeds, scoring with the env's *own* reward, so the curve
reads on the same axes as model-free results (episode return over environment steps).

The tasks (wrapper and reward; budget per seed):

* ``MountainCarContinuous``: :class:`~torchgpvi.wrappers.ScaleObservation`;
  ``-(x - x_goal)^2`` on the scaled position; ``MOUNTAIN_CAR.steps``.
* ``Pendulum``: :class:`~torchgpvi.wrappers.CosSinToAngle`; ``-(th^2 + 0.1 th_dot^2)`` (the
  env's cost without the action term); ``PENDULUM_V1.steps``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from torchgpvi._validation import check_int
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.rewards import QuadraticReward, Reward
from torchgpvi.sb3 import LearnStep
from torchgpvi.statistics import curve_arrays
from torchgpvi.wrappers import CosSinToAngle, ScaleObservation

__all__ = ["GymTask", "MOUNTAIN_CAR", "PENDULUM_V1", "TASKS", "evaluate_greedy", "run_curve"]


@dataclass(frozen=True)
class GymTask:
    """One Gymnasium task of the curves.

    Attributes:
        name: short name (the results file's key).
        env_id: the Gymnasium id.
        make_env: ``() -> env`` wrapped so that the observation is the state.
        make_reward: ``(env) -> Reward`` of the wrapped state.
        steps: environment steps per seed.
        eval_every: environment steps between evaluations.
        eval_seeds: reset seeds of the greedy evaluation episodes.
        settings: agent settings on top of ``from_env``'s derived ones (compute budgets).
    """

    name: str
    env_id: str
    make_env: Callable[[], gym.Env]
    make_reward: Callable[[gym.Env], Reward]
    steps: int
    eval_every: int
    eval_seeds: tuple[int, ...]
    settings: dict[str, Any] = field(default_factory=dict)


def _mountain_car() -> gym.Env:
    return ScaleObservation(gym.make("MountainCarContinuous-v0"))


def _mountain_car_reward(env: gym.Env) -> Reward:
    goal = env.get_wrapper_attr("to_state")([0.45, 0.0])  # the goal position, scaled
    return QuadraticReward([1.0, 0.0], target=goal)


def _pendulum() -> gym.Env:
    return CosSinToAngle(gym.make("Pendulum-v1"))


def _pendulum_reward(env: gym.Env) -> Reward:
    return QuadraticReward([1.0, 0.1], periodic=[0])


_BUDGET = {
    "capacity_dynamics": 300,
    "capacity_value": 400,
    "train_every": 50,
    "hyper_steps": 30,
    "background": False,
}
"""Compute budgets (not tuned for learning): capped support sets, a hyperparameter round every
50 steps of 30 Adam steps (the pendulum preset's every 10 of 50 cost 85% of a step here); the
learning in ``observe`` (``background=False``), so that a seed reproduces its curve."""

MOUNTAIN_CAR = GymTask(
    name="MountainCarContinuous-v0",
    env_id="MountainCarContinuous-v0",
    make_env=_mountain_car,
    make_reward=_mountain_car_reward,
    steps=3000,
    eval_every=500,
    eval_seeds=(10_000,),
    settings=dict(_BUDGET),
)

PENDULUM_V1 = GymTask(
    name="Pendulum-v1",
    env_id="Pendulum-v1",
    make_env=_pendulum,
    make_reward=_pendulum_reward,
    steps=1500,
    eval_every=150,
    eval_seeds=(10_000, 10_001, 10_002),
    settings=dict(_BUDGET),
)

TASKS: dict[str, GymTask] = {t.name: t for t in (MOUNTAIN_CAR, PENDULUM_V1)}
"""The tasks by name."""


def evaluate_greedy(agent: OnlineValueIteration, env: gym.Env, seeds: tuple[int, ...]) -> float:
    """Mean undiscounted return of the greedy policy (``agent.predict``) over episodes reset
    with ``seeds`` (the env's own reward, until it terminates or truncates)."""
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            action, _ = agent.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
            total += float(r)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run_curve(
    task: GymTask, seed: int, *, steps: int | None = None, eval_every: int | None = None
) -> dict[str, Any]:
    """Learn ``task`` with one seed and evaluate along the way.

    Args:
        task: the task.
        seed: seeds the agent (``from_env(seed=...)``) and the env's first reset.
        steps, eval_every: override the task's budget (tests use tiny ones).

    Returns:
        ``{"steps": [0, e, 2e, ...], "returns": [...], "wall_s": ..., "n_dynamics": ...,
        "n_value": ..., "ms_per_step": ...}``; ``returns[i]`` is the greedy return after
        ``steps[i]`` environment steps.
    """
    steps = check_int(task.steps if steps is None else steps, "steps", minimum=1)
    every = check_int(
        task.eval_every if eval_every is None else eval_every, "eval_every", minimum=1
    )
    torch.manual_seed(seed)
    env, eval_env = task.make_env(), task.make_env()
    env.action_space.seed(seed)
    agent = OnlineValueIteration.from_env(env, task.make_reward(env), seed=seed, **task.settings)
    points, returns = [0], [evaluate_greedy(agent, eval_env, task.eval_seeds)]

    def on_step(info: LearnStep) -> None:
        if info.num_timesteps % every == 0 or info.num_timesteps == steps:
            points.append(info.num_timesteps)
            returns.append(evaluate_greedy(agent, eval_env, task.eval_seeds))

    t0 = time.perf_counter()
    agent.learn(steps, callback=on_step, env=env, seed=seed)
    wall = time.perf_counter() - t0
    agent.close()
    env.close()
    eval_env.close()
    return {
        "steps": points,
        "returns": returns,
        "wall_s": wall,
        "n_dynamics": len(agent.dynamics),
        "n_value": len(agent.value),
        "config": agent.config.to_dict(),
    }


# ------------------------------------------------------------------------- the docs' table
def markdown_tables(results: dict[str, Any], reference: dict[str, Any]) -> str:
    """The docs' tables: per task, the greedy return over environment steps (median and
    quartiles over seeds, each seed's value), then the published model-free figures.

    Args:
        results: ``{"tasks": {name: {"env_id": ..., "seeds": {...}}}}`` (the benchmark's JSON,
            merged over files).
        reference: the cited published figures (``docs/data/gym_reference.json``).
    """
    from torchgpvi.statistics import episode_quartiles

    out: list[str] = []
    for name, task in results["tasks"].items():
        steps, returns, seeds = curve_arrays(task)
        q25, med, q75 = episode_quartiles(returns)
        first = next(iter(task["seeds"].values()))
        cfg = first["config"]
        out.append(f"### {name}\n")
        out.append(
            f"{len(seeds)} seeds ({', '.join(map(str, seeds))}); greedy return with the env's own "
            f"reward (mean over {len(TASKS[name].eval_seeds)} evaluation episode(s) with fixed "
            f"reset seeds) after each number of environment steps; support sets capped at "
            f"{cfg['dynamics']['budget']} (GP^d) and {cfg['value']['budget']} (GP^v) points, "
            f"`nu` = {cfg['dynamics']['nu']:.3g}, {cfg['value']['preload']} preloaded value "
            f"states. Wall time per seed (learning and evaluations, 2 shared cores, niced): "
            f"{', '.join(f'{first_s:.0f} s' for first_s in _walls(task))}.\n"
        )
        head = "| env steps | median | q25 | q75 | " + " | ".join(f"seed {s}" for s in seeds)
        out.append(head + " |")
        out.append("|" + "---:|" * (4 + len(seeds)))
        for j, st in enumerate(steps):
            cells = [f"{int(st)}", f"{med[j]:.1f}", f"{q25[j]:.1f}", f"{q75[j]:.1f}"]
            cells += [f"{returns[i, j]:.1f}" for i in range(len(seeds))]
            out.append("| " + " | ".join(cells) + " |")
        refs = reference["tasks"].get(task["env_id"], [])
        if refs:
            out.append("")
            out.append(
                f"Model-free reference, {task['env_id']} (published: the RL Zoo's trained "
                f"agents, one run each; [{reference['url']}]({reference['url']})):\n"
            )
            out.append("| algorithm | mean return | std | trained for |")
            out.append("|---|---:|---:|---:|")
            for r in refs:
                out.append(
                    f"| {r['algo']} | {r['mean_reward']:.1f} | {r['std_reward']:.1f} | "
                    f"{r['n_timesteps']} steps |"
                )
        out.append("")
    return "\n".join(out)


def _walls(task: dict[str, Any]) -> list[float]:
    return [float(task["seeds"][s]["wall_s"]) for s in sorted(task["seeds"], key=int)]
