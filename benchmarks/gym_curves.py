#!/usr/bin/env python
"""Learning curves on Gymnasium's Pendulum-v1 and MountainCarContinuous-v0 (seeds x steps),
scored as the RL Zoo scores (mean ± std of greedy episodes from random starts).

    python benchmarks/gym_curves.py --tasks Pendulum-v1 "Pendulum-v1 (closed-form reward)" \
        --jobs 2 --json docs/data/gym_curves_pendulum.json
    python benchmarks/gym_curves.py --tasks MountainCarContinuous-v0 --jobs 2 \
        --json docs/data/gym_curves_mountaincar.json
    python benchmarks/gym_curves.py --tasks Pendulum-v1 --set value_noise_fraction=0.24 \
        --jobs 2 --json docs/data/gym_noise_fraction_probe.json
    python benchmarks/gym_curves.py --tasks Pendulum-v1 --seeds 0 --steps 400 --eval-every 200

Each seed learns through ``OnlineValueIteration.from_env`` (its defaults; no reward given, so
the env's own reward is learned) + ``learn``, and is evaluated greedily (``predict``) every
``--eval-every`` environment steps over 10 episodes reset with ``seed=k``, k = 0..9, with the
env's own reward (:mod:`torchgpvi.experiments.gym_curves`). ``--jobs 2`` runs two (task, seed)
runs at a time (one torch thread each: on a 2-core machine the learning wall times are then
those of a loaded machine, and the table says ms per step as measured). ``--set KEY=VALUE``
makes a probe: the setting on top of every task's, recorded in the task's key (such files are
not named ``gym_curves_*.json``, so the docs' tables never show them). The JSON is rewritten
after every seed (a stopped run keeps what it finished); ``benchmarks/render_gym_curves.py``
renders the docs' tables and figure from it.
"""

from __future__ import annotations

import argparse
import dataclasses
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
    p.add_argument("--jobs", type=int, default=1, help="(task, seed) runs at a time")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a flat agent setting on top of every task's (a JSON value, else a string): a "
        "probe, recorded in the task's key",
    )
    p.add_argument("--json", default=None, help="results file (rewritten after every seed)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out: dict[str, object] = {"machine": machine("cpu"), "tasks": {}}
    if args.json and os.path.exists(args.json):
        with open(args.json) as fh:
            out["tasks"] = json.load(fh).get("tasks", {})
    extra = dict(_setting(kv) for kv in args.set)
    work = []
    for name in args.tasks:
        task = TASKS[name]
        if extra:  # a probe: the settings in its key and its record
            task = dataclasses.replace(task, settings={**task.settings, **extra})
            name = f"{name} [{', '.join(f'{k}={v}' for k, v in extra.items())}]"
        out["tasks"].setdefault(name, {"env_id": task.env_id, "settings": extra, "seeds": {}})
        work += [
            (name, task, seed, args.steps, args.eval_every, args.threads) for seed in args.seeds
        ]
    if args.jobs > 1:  # every (task, seed) in one pool: the cores stay busy across tasks
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
            for item, res in zip(work, pool.map(_one, work)):
                _record(out, item[0], item[2], res, args.json)
    else:
        for item in work:
            _record(out, item[0], item[2], _one(item), args.json)
    return out


def _setting(kv: str) -> tuple[str, object]:
    key, _, value = kv.partition("=")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _one(item: tuple) -> dict[str, object]:
    _, task, seed, steps, eval_every, threads = item
    torch.set_num_threads(threads)
    return run_curve(task, seed, steps=steps, eval_every=eval_every)


def _record(out: dict, name: str, seed: int, res: dict, path: str | None) -> None:
    out["tasks"][name]["seeds"][str(seed)] = res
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
