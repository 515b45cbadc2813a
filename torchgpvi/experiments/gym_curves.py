"""Learning curves on Gymnasium's own environments, scored as the RL Baselines3 Zoo scores.

Each task is an env the project does not ship and
:meth:`~torchgpvi.OnlineValueIteration.from_env`'s derived defaults, nothing else: no reward is
given, so the agent learns the env's own (:mod:`torchgpvi.learned_reward`), and no setting is
tuned. :func:`run_curve` learns with ``agent.learn`` and, every ``eval_every`` environment steps,
scores the greedy policy (``agent.predict``) over 10 episodes reset with ``seed=k``, ``k = 0 ..
9`` (the env's own random starts: the pendulum hanging in some), each with the env's own
reward, as the Zoo reports its trained agents (mean and standard deviation over episodes).

The tasks:

* ``Pendulum-v1``: :class:`~torchgpvi.wrappers.CosSinToAngle` (the observation ``(cos, sin,
  theta_dot)`` becomes the state ``(theta, theta_dot)``); 2,000 steps.
* ``Pendulum-v1 (closed-form reward)``: the same with the closed-form reward of the state
  ``-(theta^2 + 0.1 theta_dot^2)`` (the env's cost without its action term), the exact path of
  eq. 7, for the learned-vs-closed-form comparison.
* ``MountainCarContinuous-v0``: no wrapper (``from_env``'s per-coordinate distance scales);
  5,000 steps.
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
from torchgpvi.wrappers import CosSinToAngle

__all__ = [
    "EVAL_SEEDS",
    "GymTask",
    "MOUNTAIN_CAR",
    "PENDULUM_V1",
    "PENDULUM_V1_CLOSED",
    "TASKS",
    "curve_arrays",
    "evaluate_greedy",
    "markdown_tables",
    "pooled",
    "reward_comparison",
    "run_curve",
]

EVAL_SEEDS = tuple(range(10))
"""The evaluation episodes' reset seeds: ``reset(seed=k)``, ``k = 0 .. 9``."""


@dataclass(frozen=True)
class GymTask:
    """One Gymnasium task of the curves.

    Attributes:
        name: the results file's key.
        env_id: the Gymnasium id.
        make_env: ``() -> env`` wrapped so that the observation is the state.
        make_reward: ``(env) -> Reward`` of the state (the closed-form path), or ``None``: the
            agent learns the env's reward.
        steps: environment steps per seed.
        eval_every: environment steps between evaluations.
        eval_seeds: reset seeds of the greedy evaluation episodes.
        settings: agent settings on top of ``from_env``'s derived ones (none for the tasks
            here).
    """

    name: str
    env_id: str
    make_env: Callable[[], gym.Env]
    make_reward: Callable[[gym.Env], Reward] | None
    steps: int
    eval_every: int
    eval_seeds: tuple[int, ...] = EVAL_SEEDS
    settings: dict[str, Any] = field(default_factory=dict)


def _pendulum() -> gym.Env:
    return CosSinToAngle(gym.make("Pendulum-v1"))


def _pendulum_reward(env: gym.Env) -> Reward:
    return QuadraticReward([1.0, 0.1], periodic=[0])


def _mountain_car() -> gym.Env:
    return gym.make("MountainCarContinuous-v0")


PENDULUM_V1 = GymTask("Pendulum-v1", "Pendulum-v1", _pendulum, None, steps=2000, eval_every=500)
PENDULUM_V1_CLOSED = GymTask(
    "Pendulum-v1 (closed-form reward)",
    "Pendulum-v1",
    _pendulum,
    _pendulum_reward,
    steps=2000,
    eval_every=500,
)
MOUNTAIN_CAR = GymTask(
    "MountainCarContinuous-v0",
    "MountainCarContinuous-v0",
    _mountain_car,
    None,
    steps=5000,
    eval_every=1000,
)

TASKS: dict[str, GymTask] = {t.name: t for t in (PENDULUM_V1, PENDULUM_V1_CLOSED, MOUNTAIN_CAR)}
"""The tasks by name."""


def evaluate_greedy(
    agent: OnlineValueIteration, env: gym.Env, seeds: tuple[int, ...]
) -> list[float]:
    """Undiscounted returns of the greedy policy (``agent.predict``), one episode per reset
    seed in ``seeds``, with the env's own reward, each until it terminates or truncates."""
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
    return returns


def run_curve(
    task: GymTask, seed: int, *, steps: int | None = None, eval_every: int | None = None
) -> dict[str, Any]:
    """Learn ``task`` with one seed and evaluate along the way.

    Args:
        task: the task.
        seed: seeds the agent (``from_env(seed=...)``) and the env's first reset.
        steps, eval_every: override the task's budget (tests use tiny ones).

    Returns:
        ``{"steps": [0, e, 2e, ...], "returns": [...], "std": [...], "episode_returns":
        [[...], ...], "learn_s": [...], "wall_s", "ms_per_step", "eval_s", "n_dynamics",
        "n_value", "n_reward", "config"}``: ``returns[i]`` and ``std[i]`` are the mean and
        standard deviation over the evaluation episodes (``episode_returns[i]``) after
        ``steps[i]`` environment steps; ``learn_s[i]`` the learning wall time until then
        (evaluations excluded); ``wall_s`` the learning wall time in all.
    """
    steps = check_int(task.steps if steps is None else steps, "steps", minimum=1)
    every = check_int(
        task.eval_every if eval_every is None else eval_every, "eval_every", minimum=1
    )
    torch.manual_seed(seed)
    env, eval_env = task.make_env(), task.make_env()
    env.action_space.seed(seed)
    reward = None if task.make_reward is None else task.make_reward(env)
    agent = OnlineValueIteration.from_env(env, reward, seed=seed, **task.settings)
    clock = {"eval": 0.0}
    points: list[int] = []
    episodes: list[list[float]] = []
    learn_s: list[float] = []

    def evaluate(n: int, t_learn: float) -> None:
        t0 = time.perf_counter()
        points.append(n)
        episodes.append(evaluate_greedy(agent, eval_env, task.eval_seeds))
        learn_s.append(t_learn)
        clock["eval"] += time.perf_counter() - t0

    evaluate(0, 0.0)
    first_eval = clock["eval"]
    clock["eval"] = 0.0  # the learning clock starts after the first evaluation
    start = time.perf_counter()

    def on_step(info: LearnStep) -> None:
        if info.num_timesteps % every == 0 or info.num_timesteps == steps:
            evaluate(info.num_timesteps, time.perf_counter() - start - clock["eval"])

    agent.learn(steps, callback=on_step, env=env, seed=seed)
    wall = time.perf_counter() - start - clock["eval"]
    agent.close()
    env.close()
    eval_env.close()
    return {
        "steps": points,
        "returns": [float(np.mean(e)) for e in episodes],
        "std": [float(np.std(e)) for e in episodes],
        "episode_returns": episodes,
        "eval_seeds": list(task.eval_seeds),
        "learn_s": learn_s,
        "wall_s": wall,
        "ms_per_step": 1e3 * wall / steps,
        "eval_s": first_eval + clock["eval"],
        "n_dynamics": len(agent.dynamics),
        "n_value": len(agent.value),
        "n_reward": len(agent.reward.model) if agent.learns_reward else 0,
        "config": agent.config.to_dict(),
    }


# ------------------------------------------------------------------------- the docs' tables
def pooled(task: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A task's evaluations pooled over seeds and episodes: ``(steps E, mean E, std E,
    episodes per step)``."""
    seeds = sorted(task["seeds"], key=int)
    steps = np.asarray(task["seeds"][seeds[0]]["steps"])
    eps = np.array([task["seeds"][s]["episode_returns"] for s in seeds])  # S x E x K
    flat = eps.transpose(1, 0, 2).reshape(len(steps), -1)
    return steps, flat.mean(1), flat.std(1), flat.shape[1]


def _curve_table(name: str, task: dict[str, Any]) -> list[str]:
    steps, returns, seeds = curve_arrays(task)
    _, mean, std, n = pooled(task)
    runs = [task["seeds"][str(s)] for s in seeds]
    learn = np.array([r["learn_s"] for r in runs])
    reward = (
        "the env's own reward learned (GP^r)"
        if runs[0]["n_reward"] > 0
        else "a closed-form reward of the state"
    )
    ms = [f"{r['ms_per_step']:.0f}" for r in runs]
    out = [f"### {name}\n"]
    out.append(
        f"{len(seeds)} seeds ({', '.join(map(str, seeds))}), `from_env` defaults, {reward}; "
        f"greedy return with the env's own reward, mean ± std over {n} episodes "
        f"({len(runs[0]['eval_seeds'])} random starts `reset(seed=k)`, k = 0..9, per seed), and "
        f"each seed's mean; learning wall time (evaluations excluded, mean over seeds). "
        f"`learn` took {np.mean([r['ms_per_step'] for r in runs]):.0f} ms per step "
        f"(seeds: {', '.join(ms)}); support sets at "
        f"the end: GP^d {', '.join(str(r['n_dynamics']) for r in runs)}, GP^v "
        f"{', '.join(str(r['n_value']) for r in runs)}"
        + (f", GP^r {', '.join(str(r['n_reward']) for r in runs)}" if runs[0]["n_reward"] else "")
        + ".\n"
    )
    out.append(
        "| env steps | mean ± std | "
        + " | ".join(f"seed {s}" for s in seeds)
        + " | learning wall time |"
    )
    out.append("|---:|---:|" + "---:|" * len(seeds) + "---:|")
    for j, st in enumerate(steps):
        cells = [f"{int(st)}", f"{mean[j]:.1f} ± {std[j]:.1f}"]
        cells += [f"{returns[i, j]:.1f}" for i in range(len(seeds))]
        cells.append(f"{learn[:, j].mean():.0f} s")
        out.append("| " + " | ".join(cells) + " |")
    out.append("")
    return out


def zoo_table(results: dict[str, Any], reference: dict[str, Any]) -> list[str]:
    """The RL Zoo's columns (``algo | env_id | mean_reward | std_reward | n_timesteps |
    eval_episodes``): our pooled rows after each evaluated step count (not 0), the Zoo's
    published rows beside them."""
    out = ["| algo | env_id | mean_reward | std_reward | n_timesteps | eval_episodes |"]
    out.append("|---|---|---:|---:|---:|---:|")
    envs: list[str] = []
    for name, task in results["tasks"].items():
        steps, mean, std, n = pooled(task)
        algo = "torchgpvi" + (" (closed-form reward)" if "closed-form" in name else "")
        for j, st in enumerate(steps):
            if st > 0:
                out.append(
                    f"| {algo} | {task['env_id']} | {mean[j]:.1f} | {std[j]:.1f} | {int(st)} | "
                    f"{n} |"
                )
        if task["env_id"] not in envs:
            envs.append(task["env_id"])
    for env_id in envs:
        for r in reference["tasks"].get(env_id, []):
            out.append(
                f"| {r['algo']} (RL Zoo) | {env_id} | {r['mean_reward']:.1f} | "
                f"{r['std_reward']:.1f} | {r['n_timesteps']} | {r['eval_episodes']} |"
            )
    out.append("")
    return out


def reward_comparison(
    learned: dict[str, Any], closed: dict[str, Any], n_boot: int = 10_000, seed: int = 0
) -> list[dict[str, float]]:
    """The learned reward against the closed form on the same env, seeds and starts: per
    evaluated step, both pooled means and the mean of the paired differences (learned minus
    closed, one pair per seed and start) with a 95 % bootstrap interval (``n_boot`` resamples
    of the pairs, ``numpy.random.default_rng(seed)``).

    Raises:
        ValueError: if the two were not evaluated at the same steps, seeds and starts.
    """
    seeds = sorted(learned["seeds"], key=int)
    if seeds != sorted(closed["seeds"], key=int):
        raise ValueError("learned/closed: different seeds")
    a = np.array([learned["seeds"][s]["episode_returns"] for s in seeds])  # S x E x K
    b = np.array([closed["seeds"][s]["episode_returns"] for s in seeds])
    steps = learned["seeds"][seeds[0]]["steps"]
    if a.shape != b.shape or steps != closed["seeds"][seeds[0]]["steps"]:
        raise ValueError("learned/closed: evaluated at different steps or starts")
    rng = np.random.default_rng(seed)
    out = []
    for j, st in enumerate(steps):
        d = (a[:, j] - b[:, j]).reshape(-1)
        boot = d[rng.integers(0, d.size, size=(n_boot, d.size))].mean(1)
        lo, hi = np.quantile(boot, [0.025, 0.975])
        out.append(
            {
                "steps": int(st),
                "learned": float(a[:, j].mean()),
                "closed": float(b[:, j].mean()),
                "difference": float(d.mean()),
                "low": float(lo),
                "high": float(hi),
            }
        )
    return out


def _comparison_table(results: dict[str, Any]) -> list[str]:
    tasks = results["tasks"]
    pairs = [
        (name, f"{name} (closed-form reward)")
        for name in tasks
        if f"{name} (closed-form reward)" in tasks
    ]
    out: list[str] = []
    for learned, closed in pairs:
        rows = reward_comparison(tasks[learned], tasks[closed])
        out.append(f"### {learned}: the learned reward against the closed form\n")
        out.append(
            "The same seeds and starts; the difference is learned minus closed form, averaged "
            "over the (seed, start) pairs, with a 95 % bootstrap interval over the pairs (an "
            "interval that holds 0: no difference this run can show).\n"
        )
        out.append("| env steps | learned | closed form | difference | 95 % interval |")
        out.append("|---:|---:|---:|---:|---:|")
        for r in rows:
            out.append(
                f"| {r['steps']} | {r['learned']:.1f} | {r['closed']:.1f} | "
                f"{r['difference']:+.1f} | [{r['low']:+.1f}, {r['high']:+.1f}] |"
            )
        out.append("")
    return out


def markdown_tables(results: dict[str, Any], reference: dict[str, Any]) -> str:
    """The docs' tables: per task, the curve (pooled mean ± std, each seed, wall time), then
    one table in the RL Zoo's columns with the published rows.

    Args:
        results: ``{"tasks": {name: {"env_id": ..., "seeds": {...}}}}`` (the benchmark's JSON,
            merged over files).
        reference: the cited published figures (``docs/data/gym_reference.json``).
    """
    out: list[str] = []
    for name, task in results["tasks"].items():
        out += _curve_table(name, task)
    out.append("### In the RL Zoo's columns\n")
    out.append(
        f"Ours pooled over seeds and episodes; theirs one trained agent each, from "
        f"[{reference['url']}]({reference['url']}) (published, not measured here).\n"
    )
    out += zoo_table(results, reference)
    out += _comparison_table(results)
    return "\n".join(out)
