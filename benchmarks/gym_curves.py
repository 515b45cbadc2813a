#!/usr/bin/env python
"""Learning curves on Gymnasium's Pendulum-v1 and MountainCarContinuous-v0 (seeds x steps),
scored as the RL Zoo scores (mean ± std of greedy episodes from random starts).

    python benchmarks/gym_curves.py --tasks Pendulum-v1 --json docs/data/gym_curves_pendulum.json
    python benchmarks/gym_curves.py --tasks "Pendulum-v1 (closed-form reward)" \
        --json docs/data/gym_curves_pendulum_closed.json
    python benchmarks/gym_curves.py --tasks MountainCarContinuous-v0 \
        --json docs/data/gym_curves_mountaincar.json
    python benchmarks/gym_curves.py --tasks Pendulum-v1 --seeds 0 --steps 400 --eval-every 200

Each seed learns through ``OnlineValueIteration.from_env`` (its defaults; no reward given, so
the env's own reward is learned) + ``learn``, and is evaluated greedily (``predict``) every
``--eval-every`` environment steps over 10 episodes reset with ``seed=k``, k = 0..9, with the
env's own reward (:mod:`torchgpvi.experiments.gym_curves`). ``--jobs 2`` runs two seeds at a
time (one torch thread each: on a 2-core machine the learning wall times are then those of a
loaded machine, and the table says ms per step as measured). The JSON is rewritten after every
seed (a stopped run keeps what it finished); ``benchmarks/render_gym_curves.py`` renders the
docs' tables and figure from it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import machine
from torchgpvi.experiments.gym_curves import TASKS, run_curve


def main(argv: list[str] | None = None) -> dict[str, object]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=None, help="steps per seed (default: the task's)")
    p.add_argument("--eval-every", type=int, default=None, help="steps between evaluations")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1, help="seeds learned at a time")
    p.add_argument("--json", default=None, help="results file (rewritten after every seed)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out: dict[str, object] = {"machine": machine("cpu"), "tasks": {}}
    if args.json and os.path.exists(args.json):
        with open(args.json) as fh:
            out["tasks"] = json.load(fh).get("tasks", {})
    for name in args.tasks:
        task = TASKS[name]
        runs = out["tasks"].setdefault(name, {"env_id": task.env_id, "seeds": {}})
        work = [(task, seed, args.steps, args.eval_every, args.threads) for seed in args.seeds]
        if args.jobs > 1:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
                results = pool.map(_one, work)
                for (_, seed, *_), res in zip(work, results):
                    _record(out, runs, name, seed, res, args.json)
        else:
            for item in work:
                _record(out, runs, name, item[1], _one(item), args.json)
    return out


def _one(item: tuple) -> dict[str, object]:
    task, seed, steps, eval_every, threads = item
    torch.set_num_threads(threads)
    return run_curve(task, seed, steps=steps, eval_every=eval_every)


def _record(out: dict, runs: dict, name: str, seed: int, res: dict, path: str | None) -> None:
    runs["seeds"][str(seed)] = res
    cells = [f"{m:.1f} ± {s:.1f}" for m, s in zip(res["returns"], res["std"])]
    print(
        f"{name} seed {seed}: {cells} at steps {res['steps']} "
        f"(learning {res['wall_s']:.0f} s, {res['ms_per_step']:.0f} ms per step)",
        flush=True,
    )
    if path:
        tmp = path + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(out, fh, indent=1)
        os.replace(tmp, path)


if __name__ == "__main__":
    main(sys.argv[1:])
