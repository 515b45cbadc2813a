#!/usr/bin/env python
"""How often would a 3-seed run meet issue "Gymnasium from the bottom"'s Pendulum-v1 targets?
A bootstrap over the seeds of ``benchmarks/learn_speed.py``'s results.

    python benchmarks/gym_target_odds.py --json docs/data/gym_target_odds.json

For each schedule of ``--runs`` (``learned``: the env's reward learned; ``new``: the closed
form) it draws ``--seeds`` seeds with replacement ``--draws`` times and scores each draw as the
targets are scored: the mean over the drawn seeds of each seed's greedy return over the 10
random starts, after each checkpoint. Per target (``--target STEPS=RETURN``): the fraction of
draws that meet it, and the 5 / 50 / 95 % quantiles of the drawn means.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from benchmarks.common import machine


def odds(
    means: np.ndarray, checkpoints: list[int], targets: dict[int, float], seeds: int, draws: int
) -> dict[str, dict[str, float]]:
    """``means``: ``runs x checkpoints`` (each run's mean over its starts) -> per target
    ``{"p_meet", "q05", "q50", "q95"}`` of the mean over ``seeds`` drawn runs."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, means.shape[0], size=(draws, seeds))
    drawn = means[idx].mean(axis=1)  # draws x checkpoints
    out = {}
    for steps, bound in targets.items():
        col = drawn[:, checkpoints.index(steps)]
        q05, q50, q95 = np.quantile(col, [0.05, 0.5, 0.95])
        out[f">= {bound:g} after {steps}"] = {
            "p_meet": float(np.mean(col >= bound)),
            "q05": float(q05),
            "q50": float(q50),
            "q95": float(q95),
        }
    return out


def main(argv: list[str] | None = None) -> dict[str, object]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--runs", default="docs/data/learn_speed.json")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--draws", type=int, default=20_000)
    p.add_argument("--target", action="append", default=None, metavar="STEPS=RETURN")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    targets = {
        int(k): float(v)
        for k, _, v in (t.partition("=") for t in (args.target or ["1000=-150", "2000=-145"]))
    }
    with open(args.runs) as fh:
        runs = json.load(fh)["runs"]
    out: dict[str, object] = {"machine": machine("cpu"), "runs": args.runs, "schedules": {}}
    for schedule in sorted({r["schedule"] for r in runs}):
        rs = [r for r in runs if r["schedule"] == schedule]
        cps = rs[0]["checkpoints"]
        means = np.array([r["mean"] for r in rs])
        res = odds(means, cps, targets, args.seeds, args.draws)
        out["schedules"][schedule] = {"n_runs": len(rs), "targets": res}
        for name, r in res.items():
            print(
                f"{schedule} ({len(rs)} seeds), {args.seeds} drawn, {name}: "
                f"P(meet) {r['p_meet']:.2f}, mean q05/q50/q95 "
                f"{r['q05']:.1f} / {r['q50']:.1f} / {r['q95']:.1f}"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
