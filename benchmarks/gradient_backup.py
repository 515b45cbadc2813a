#!/usr/bin/env python
"""Grid against gradient backups: the Q a sweep reaches and what it costs, side by side.

    python benchmarks/gradient_backup.py                  # the main job after 10 episodes
    python benchmarks/gradient_backup.py --episodes 1 --reps 2 --quick

Two agents, each timed in one run on one torch thread: the deterministic pendulum preset after
``--episodes`` episodes of learning (the main job's support sets and learned hyperparameters)
and the scenario agent at the paper's sizes (110 value x 140 dynamics points). For each
backup: its median time, the ratio to the 41-action grid's time, the mean and largest shortfall
of its values ``max_a Q`` below a 201-action grid's (the reference optimum on the interval),
and the fraction of states where it reaches at least the 41-action grid's value. The gradient
backups start from a coarse grid of 3 or 5 actions and refine every state's argmax at once
(:meth:`torchgpvi.value_iteration.QFunction.backup_gradient`). Needs the CPU to itself.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import header, machine, measure, table, write_json
from torchgpvi import settings
from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.testing import scenario_agent
from torchgpvi.training import train


def compare(agent, reps: int, variants: list[tuple[int, int]]) -> list[dict[str, object]]:
    """One row per backup: ``grid P`` for P in 21, 41 and ``C + K steps`` per variant."""
    qf = agent.q_function
    S = agent.value.inputs
    lo, hi = agent.action_low, agent.action_high

    def grid(p: int) -> torch.Tensor:
        return agent._make_grid(p)

    rows = []
    with torch.no_grad(), settings.validate_inputs(False):
        ref = qf.backup(S, grid(201)).values
        g41 = qf.backup(S, grid(41)).values
        backups: list[tuple[str, Callable[[], torch.Tensor]]] = []
        for p in (21, 41):
            G = grid(p)
            backups.append((f"grid {p}", lambda G=G: qf.backup(S, G).values))
        for c, k in variants:
            C = grid(c)
            backups.append(
                (
                    f"{c}-point grid + {k} gradient steps",
                    lambda C=C, k=k: qf.backup_gradient(S, C, lo, hi, steps=k).values,
                )
            )
        t41 = None
        for name, fn in backups:
            ms = 1e3 * measure(fn, reps, warmup=1).median
            v = fn()
            if name == "grid 41":
                t41 = ms
            gap = ref - v
            rows.append(
                {
                    "backup": name,
                    "ms": ms,
                    "mean_shortfall": float(gap.mean()),
                    "max_shortfall": float(gap.max()),
                    "reaches_grid41": float((v >= g41 - 1e-9).double().mean()),
                }
            )
    for r in rows:
        r["ms_vs_grid41"] = r["ms"] / t41 if t41 else float("nan")
    return rows


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10, help="episodes the preset learns first")
    ap.add_argument("--reps", type=int, default=10, help="timed repetitions of each backup")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="two variants only")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.reps < 1 or a.episodes < 0:
        ap.error("--reps must be >= 1 and --episodes >= 0")
    torch.set_num_threads(1)
    info = machine("cpu")
    print(header("benchmarks/gradient_backup.py: grid against gradient backups", info))
    variants = [(5, 5), (3, 10)] if a.quick else [(3, 5), (3, 10), (5, 5), (5, 10), (5, 20)]
    learned = pendulum_agent(a.seed, background=False)
    train(PaperPendulum(), learned, a.episodes, seed=a.seed)
    paper, _ = scenario_agent(110, 140, 41, seed=a.seed)
    results = {}
    for key, agent, title in (
        ("main_job", learned, f"the main job after {a.episodes} episodes"),
        ("paper_sizes", paper, "the paper's sizes (scenario agent)"),
    ):
        rows = compare(agent, a.reps, variants)
        results[key] = {"value_points": len(agent.value), "rows": rows}
        print(f"\n{title}: {len(agent.value)} value x {len(agent.dynamics)} dynamics points")
        print(
            table(
                ["backup", "ms", "x grid-41 time", "mean shortfall", "max shortfall", "reaches 41"],
                [
                    [
                        r["backup"],
                        f"{r['ms']:.2f}",
                        f"{r['ms_vs_grid41']:.2f}",
                        f"{r['mean_shortfall']:.1e}",
                        f"{r['max_shortfall']:.1e}",
                        f"{100 * r['reaches_grid41']:.0f} %",
                    ]
                    for r in rows
                ],
            )
        )
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "results": results})
        print(f"wrote {a.json}")
    return results


if __name__ == "__main__":
    main()
