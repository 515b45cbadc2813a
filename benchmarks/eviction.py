#!/usr/bin/env python
"""Eviction rules on the pendulum learning curve: oldest-first against informative.

    python benchmarks/eviction.py                              # 10 seeds x 10 episodes, 150 / 250
    python benchmarks/eviction.py --seeds 2 --episodes 2 --json out.json   # a smoke run

Both support sets get a budget (``--budget-dynamics``, ``--budget-value``); one setting evicts
the oldest point of a full set, the other the point whose removal changes the posterior mean
least (the leave-one-out score of :mod:`torchgpvi.gp.eviction`), in both sets. The agent is the
deterministic one (``background=False``), so a seed gives the same run every time. Per episode
and rule: median and quartiles of the evaluation error over seeds, the median's ratio to the DP
optimum, seeds within 1.25x, the median support sizes and ms per step, printed side by side.
A thin wrapper over :mod:`torchgpvi.experiments.pendulum_curves`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks import common
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.experiments import pendulum as ex
from torchgpvi.experiments import pendulum_curves as pc

RULES = ("oldest", "informative")


def settings(budget_dynamics: int, budget_value: int, background: bool | None) -> list:
    """One :class:`~torchgpvi.experiments.pendulum_curves.Setting` per eviction rule."""
    out = []
    for rule in RULES:
        overrides: dict[str, Any] = {
            "capacity_dynamics": budget_dynamics,
            "capacity_value": budget_value,
            "eviction_dynamics": rule,
            "eviction_value": rule,
        }
        if background is not None:
            overrides["background"] = background
        out.append(pc.Setting(rule, overrides))
    return out


def side_by_side(left: str, right: str, titles: tuple[str, str]) -> str:
    """Two tables next to each other, each under its title."""
    a, b = left.splitlines(), right.splitlines()
    width = max(len(line) for line in a)
    rows = [f"{titles[0]:<{width}}   {titles[1]}"]
    for i in range(max(len(a), len(b))):
        la = a[i] if i < len(a) else ""
        lb = b[i] if i < len(b) else ""
        rows.append(f"{la:<{width}}   {lb}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0, help="seeds FIRST_SEED .. + SEEDS - 1")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--budget-dynamics", type=int, default=150, help="|D^d| budget")
    p.add_argument("--budget-value", type=int, default=250, help="|D^v| budget")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (1: in this one)")
    p.add_argument("--json", default=None, help="write the summaries and per-seed errors here")
    args = p.parse_args(argv)
    if args.first_seed < 0 or args.seeds < 1 or args.episodes < 1:
        p.error("--first-seed must be >= 0, --seeds and --episodes >= 1")
    torch.set_num_threads(1)
    background: bool | None = False
    try:
        pc.Setting("probe", {"background": False})
    except ValueError:  # an agent without the keyword: deterministic anyway
        background = None
    sts = settings(args.budget_dynamics, args.budget_value, background)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    curves = pc.run_learning_curves(sts, seeds, args.episodes, jobs=args.jobs)
    summaries = [pc.summarize(c, PENDULUM_OPTIMUM) for c in curves]
    info = common.machine("cpu")
    title = (
        f"pendulum learning curve by eviction rule: {args.seeds} seeds ({seeds.start}-"
        f"{seeds.stop - 1}), {args.episodes} episodes, budgets |D^d| <= {args.budget_dynamics}, "
        f"|D^v| <= {args.budget_value}, background={background}; optimum {PENDULUM_OPTIMUM}"
    )
    print(common.header(title, info))
    tables = [ex.format_curve_table(s) for s in summaries]
    print(side_by_side(tables[0], tables[1], (f"eviction={RULES[0]}", f"eviction={RULES[1]}")))
    if args.json:
        payload = {
            "benchmark": "eviction",
            "machine": info,
            "args": vars(args),
            "optimum": PENDULUM_OPTIMUM,
            "settings": {s.name: dict(s.overrides) for s in sts},
            "summaries": {s.setting: s.rows() for s in summaries},
            "errors": {c.setting.name: c.errors.tolist() for c in curves},
            "n_dynamics": {c.setting.name: c.n_dynamics.tolist() for c in curves},
            "n_value": {c.setting.name: c.n_value.tolist() for c in curves},
            "seconds": {c.setting.name: [r.seconds for r in c.runs] for c in curves},
        }
        common.write_json(args.json, payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
