#!/usr/bin/env python
"""Learning curves on Gymnasium's MountainCarContinuous-v0 and Pendulum-v1 (seeds x steps).

    python benchmarks/gym_curves.py --tasks Pendulum-v1 --json docs/data/gym_pendulum.json
    python benchmarks/gym_curves.py --tasks Pendulum-v1 --seeds 0 --steps 400 --eval-every 200

Each seed learns through ``OnlineValueIteration.from_env`` + ``learn`` and is evaluated greedily
(``predict``) every ``--eval-every`` environment steps with the env's own reward
(:mod:`torchgpvi.experiments.gym_curves`). The JSON is rewritten after every seed (a stopped run
keeps what it finished); ``scripts/render_gym_curves.py`` renders the docs table from it. One
torch thread per process by default (``--threads``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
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
        for seed in args.seeds:
            res = run_curve(task, seed, steps=args.steps, eval_every=args.eval_every)
            runs["seeds"][str(seed)] = res
            print(
                f"{name} seed {seed}: returns {[round(r, 1) for r in res['returns']]} "
                f"at steps {res['steps']} ({res['wall_s']:.0f} s)",
                flush=True,
            )
            if args.json:
                tmp = args.json + ".tmp"
                with open(tmp, "w") as fh:
                    json.dump(out, fh, indent=1)
                os.replace(tmp, args.json)
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
