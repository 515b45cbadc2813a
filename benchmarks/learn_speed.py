#!/usr/bin/env python
"""Deterministic ``learn`` on Pendulum-v1: wall time and greedy return, per hyperparameter schedule.

    python benchmarks/learn_speed.py --seeds 0 1 2 --steps 2000 --schedules old new \\
        --jobs 2 --json docs/data/learn_speed.json

Each (schedule, seed) builds ``OnlineValueIteration.from_env(CosSinToAngle(gym.make(
"Pendulum-v1")), QuadraticReward([1, 0.1], periodic=[0]), seed=seed, background=False)`` with
the schedule's overrides and calls ``learn(env, steps)`` once, with one torch thread. At the
checkpoints (``--checkpoints``) a ``learn`` callback pauses learning and scores the greedy
policy: ``reset(seed=k)`` of a separate env for k = 0..9, 200 steps of ``predict`` each, the
env's rewards summed; the mean and standard deviation over the 10 starts. Greedy ``predict``
draws nothing from the agent's generator, so the pauses do not change what is learned, and
their time is left out of the learning wall time. The 10 starts run in lockstep through one
batched ``predict`` (the same greedy action as one ``predict`` per start).

Schedules: ``old`` is ``from_env`` before issue 25: a round every 10 transitions
(``train_schedule="every"``) and GP^v's noise floor derived with the fraction 0.12; ``new`` is
``from_env``'s defaults as they are (the data-growth schedule, ``train_schedule="doubling"``:
rounds at 10, 20, 40, 80, 160 transitions, then every ``train_every_max``; the fraction
:data:`torchgpvi.sb3.VALUE_NOISE_FRACTION`); ``learned`` is ``new`` with no reward given (the
env's own reward learned by GP^r, :mod:`torchgpvi.learned_reward`); ``lbfgs`` is ``new`` with
``hyper_optimizer="lbfgs"``. ``--set key=value`` adds a flat setting to every run (a JSON
value, else a string); ``--seeds-of old=0,1,2`` gives one schedule its own
seeds. At most ``--jobs`` runs at once (one process each), the slowest first.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

SCHEDULES: dict[str, dict[str, Any]] = {
    "old": {"train_schedule": "every", "train_every": 10},
    "new": {},  # from_env's defaults as they are
    "learned": {},  # the same with no reward given: the env's reward learned (GP^r)
    "lbfgs": {"hyper_optimizer": "lbfgs"},
}
"""Schedule name -> flat settings over the ``from_env`` defaults."""

OLD_NOISE_FRACTION = 0.12
"""``from_env``'s GP^v noise fraction before issue 25 (``old`` uses it)."""

STARTS = range(10)
HORIZON = 200


def _env():
    import gymnasium as gym

    from torchgpvi.wrappers import CosSinToAngle

    return CosSinToAngle(gym.make("Pendulum-v1"))


def _reward():
    from torchgpvi import QuadraticReward

    return QuadraticReward([1, 0.1], periodic=[0])


def greedy_returns(agent: Any, starts=STARTS, horizon: int = HORIZON) -> list[float]:
    """The greedy policy's return from ``reset(seed=k)`` for each ``k`` in ``starts``."""
    envs = [_env() for _ in starts]
    obs = np.stack([env.reset(seed=k)[0] for env, k in zip(envs, starts)])
    total = np.zeros(len(envs))
    for _ in range(horizon):
        actions = agent.predict(obs)[0]
        for i, env in enumerate(envs):
            o, r, *_ = env.step(actions[i])
            obs[i] = o
            total[i] += r
    for env in envs:
        env.close()
    return total.tolist()


def _learn(agent: Any, env: Any, steps: int, callback: Any) -> None:
    """``agent.learn`` on ``env`` for ``steps`` steps, in either of its spellings
    (``learn(env, steps)``, or Stable-Baselines3's ``learn(steps, env=env)``)."""
    import inspect

    first = next(iter(inspect.signature(agent.learn).parameters))
    if first == "env":
        agent.learn(env, steps, callback=callback)
    else:
        agent.learn(steps, callback=callback, env=env)


def run_one(schedule: str, seed: int, steps: int, checkpoints: list[int], extra: dict) -> dict:
    """Learn one seed under one schedule; wall time, rounds and the curve."""
    import warnings

    import torch

    from torchgpvi import OnlineValueIteration

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # counted in the results (``divergences``) instead
    settings = {**SCHEDULES[schedule], **extra}
    env = _env()
    if schedule == "old" and "value_noise_floor" not in settings:  # the old derivation too
        from torchgpvi.sb3 import VALUE_NOISE_FRACTION, settings_from_spaces

        derived = settings_from_spaces(env.observation_space, env.action_space, _reward())
        settings["value_noise_floor"] = (
            derived["value_noise_floor"] * (OLD_NOISE_FRACTION / VALUE_NOISE_FRACTION) ** 2
        )
    reward = None if schedule == "learned" else _reward()
    agent = OnlineValueIteration.from_env(env, reward, seed=seed, background=False, **settings)
    marks = sorted(c for c in set(checkpoints) if 0 < c <= steps)
    curve: dict[int, list[float]] = {}
    paused = paused_cpu = 0.0

    def callback(ls: Any) -> None:
        nonlocal paused, paused_cpu
        if ls.num_timesteps in marks:
            t0, c0 = time.perf_counter(), time.process_time()
            curve[ls.num_timesteps] = greedy_returns(ls.agent)
            paused += time.perf_counter() - t0
            paused_cpu += time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    _learn(agent, env, steps, callback)
    wall = time.perf_counter() - t0 - paused
    cpu = time.process_time() - c0 - paused_cpu
    if steps not in curve:
        curve[steps] = greedy_returns(agent)
    rounds = {n: len(tr.history) for n, tr in agent.trainers.items()}
    pts = sorted(curve)
    return {
        "schedule": schedule,
        "seed": seed,
        "settings": settings,
        "training": agent.config.to_dict()["training"],
        "steps": steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "ms_per_step": 1e3 * wall / steps,
        "rounds": rounds,
        "divergences": int(agent.divergences),
        "checkpoints": pts,
        "returns": [curve[c] for c in pts],
        "mean": [float(np.mean(curve[c])) for c in pts],
        "std": [float(np.std(curve[c])) for c in pts],
    }


def _parse_set(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, _, raw = item.partition("=")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--schedules", nargs="+", default=["old", "new"], choices=list(SCHEDULES))
    p.add_argument("--checkpoints", type=int, nargs="+", default=[250, 500, 1000, 1500, 2000])
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--jobs", type=int, default=1, help="runs at once (one process each)")
    p.add_argument("--seeds-of", action="append", default=[], metavar="SCHEDULE=S,S,...")
    p.add_argument("--json", default=None, help="results file")
    args = p.parse_args(argv)
    extra = _parse_set(args.set)
    own = {
        k: [int(x) for x in v.split(",")] for k, _, v in (i.partition("=") for i in args.seeds_of)
    }
    jobs = [(s, seed) for s in args.schedules for seed in own.get(s, args.seeds)]
    jobs.sort(key=lambda j: j[0] != "old")  # the slow ones first: the pool ends sooner
    work = [(s, seed, args.steps, args.checkpoints, extra) for s, seed in jobs]
    runs = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for r in pool.map(run_one, *zip(*work)):
            runs.append(r)
            print(
                f"{r['schedule']} seed {r['seed']}: {r['wall_s']:.1f} s wall, "
                f"{r['cpu_s']:.1f} s cpu, returns "
                f"{[round(m, 1) for m in r['mean']]} at {r['checkpoints']}",
                flush=True,
            )
    from scripts.docs_blocks.timing import learn_speed_table

    print(learn_speed_table(runs), flush=True)
    import torch

    from benchmarks.common import machine

    torch.set_num_threads(1)
    out = {"machine": machine("cpu"), "overrides": extra, "jobs": args.jobs, "runs": runs}
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
