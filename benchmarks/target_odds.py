#!/usr/bin/env python
"""How often would a 10-seed run meet "median within 1.10x in every episode from the 5th"?
A bootstrap over the seed-runs of learning-curve results files (``run_target_odds``).

    python benchmarks/target_odds.py --json docs/data/target_odds.json \\
        --group real-time=docs/data/realtime_10seeds_20ep_lead_until300.json \\
        --group real-time=docs/data/realtime_10seeds_20ep_default_rerun.json \\
        --group real-time=docs/data/realtime_10seeds_20ep_seeds10-19.json \\
        --group synchronous=docs/data/value_until/until300.json \\
        --group synchronous=docs/data/value_until/held_until300.json

Each group pools the seed-runs of its files (``benchmarks/realtime.py --json`` rows or
``benchmarks/learning_curve.py --json`` runs; every file must have the same episodes), then
draws runs of ``--seeds`` seed-runs with replacement. Per group: the fraction of draws that
meet the target, the count of episodes within it (mean, 5 / 50 / 95 % quantiles), and the
fraction of seed-episodes within the bound. Seed-runs of repeated runs of the same seeds count
as separate draws of the agent.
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
from scripts.docs_blocks.pendulum import curve_errors
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.statistics import run_target_odds


def ratios_of(path: str) -> np.ndarray:
    """``seed-runs x episodes`` eval error over the optimum of one results file."""
    with open(path) as f:
        data = json.load(f)
    return curve_errors(data) / PENDULUM_OPTIMUM


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--group",
        action="append",
        required=True,
        help="LABEL=FILE[,FILE...]; repeat a label to add files",
    )
    ap.add_argument("--seeds", type=int, default=10, help="seed-runs per simulated run")
    ap.add_argument("--from", dest="first", type=int, default=5)
    ap.add_argument("--bound", type=float, default=1.10)
    ap.add_argument("--draws", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    files: dict[str, list[str]] = {}  # a label given again adds its files to the group
    for g in a.group:
        label, sep, names = g.partition("=")
        if not sep or not names:
            ap.error(f"--group: expected LABEL=FILE[,FILE...], got {g!r}")
        files.setdefault(label, []).extend(names.split(","))
    groups = {}
    for label, paths in files.items():
        mats = [ratios_of(p) for p in paths]
        if len({m.shape[1] for m in mats}) != 1:
            ap.error(f"--group {label}: the files have different numbers of episodes")
        r = np.concatenate(mats)
        odds = run_target_odds(r, a.seeds, a.first, a.bound, a.draws, a.seed)
        odds["within_fraction"] = float((r[:, a.first - 1 :] <= a.bound).mean())
        odds["files"] = paths
        groups[label] = odds
    n = next(iter(groups.values()))["episodes"]
    print(
        f"runs of {a.seeds} seed-runs drawn with replacement ({a.draws} draws): median within "
        f"{a.bound:.2f}x in every episode from the {a.first}th ({n} episodes)"
    )
    head = (
        f"{'group':<14} {'seed-runs':>9} {'meets':>7} {'episodes within: mean':>22} "
        f"{'5-50-95 %':>11} {'seed-episodes within':>21}"
    )
    print(head)
    print("-" * len(head))
    for label, o in groups.items():
        q = f"{o['within_q05']:.0f}-{o['within_q50']:.0f}-{o['within_q95']:.0f}"
        print(
            f"{label:<14} {o['seed_runs']:>9} {100 * o['meets']:>6.1f}% "
            f"{o['mean_within']:>22.1f} {q:>11} {100 * o['within_fraction']:>20.0f}%"
        )
    out = {"machine": machine("cpu"), "args": vars(a), "groups": groups}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
