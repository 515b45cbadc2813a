#!/usr/bin/env python
"""Learning curve of the agent on the paper's pendulum: seeds x episodes, printed as a table.

    python benchmarks/learning_curve.py                    # 10 seeds x 10 episodes, grid actions
    python benchmarks/learning_curve.py --action-selection gradient --json out.json

Per episode: median and quartiles of the evaluation error over seeds, the median's ratio to the
DP optimum (``torchgpvi.evaluation.PENDULUM_OPTIMUM``), and the median support-set sizes. Seeds
run in parallel processes (``--jobs``), one torch thread each. A thin wrapper over
:mod:`torchgpvi.experiments.pendulum` (``scripts/reproduce_pendulum.py`` runs several settings,
GPDP and the figures).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from torchgpvi._parallel import add_backend_arguments, use_backend_from
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.experiments import pendulum as ex
from torchgpvi.statistics import curve_figures

OPTIMUM = PENDULUM_OPTIMUM


def target_lines(curve, summary) -> list[str]:
    """:func:`curve_figures` of ``curve`` as the lines ``main`` prints (``summary`` is
    accepted for the caller's convenience; the figures come from the curve)."""
    total = np.array([r.total_steps for r in curve.runs[0].records])
    f = curve_figures(curve.errors / OPTIMUM, total)
    e = curve.errors.shape[1]
    out = []
    if f["within_110_from_3"] is not None:
        out.append(
            f"seed-episodes within 1.10x over episodes 3-{e}: {100 * f['within_110_from_3']:.0f} %"
        )
    stays = f["median_within_110_from"]
    out.append(
        "median within 1.10x from episode "
        + (f"{stays} on" if stays is not None else "- (not by the last)")
    )
    out.append(
        "transitions until the median is within 1.05x: "
        + (
            f"{f['transitions_to_105']} (episode {f['episode_to_105']})"
            if f["transitions_to_105"] is not None
            else "- (not reached)"
        )
    )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="seeds are FIRST_SEED .. FIRST_SEED + SEEDS - 1 (held-out seeds: e.g. 10)",
    )
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--action-selection", default="grid", choices=["grid", "gradient"])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an agent setting (repeatable), e.g. --set gamma=0.98",
    )
    p.add_argument("--json", default=None, help="write all per-seed records here")
    add_backend_arguments(p)
    args = p.parse_args(argv)
    use_backend_from(args)
    torch.set_num_threads(1)
    overrides = {}
    for kv in args.set:
        k, v = kv.split("=", 1)
        overrides[k] = json.loads(v)
    setting = ex.Setting("benchmark", overrides, action_selection=args.action_selection)
    if args.first_seed < 0:
        p.error("--first-seed: must be >= 0")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    (curve,) = ex.run_learning_curves([setting], seeds, args.episodes, jobs=args.jobs)
    print(
        f"pendulum learning curve: {args.seeds} seeds ({seeds.start}-{seeds.stop - 1}), "
        f"action selection {args.action_selection}, "
        f"overrides {overrides or 'none'}; optimum {OPTIMUM}"
    )
    summary = ex.summarize(curve, OPTIMUM)
    print(ex.format_curve_table(summary))
    for line in target_lines(curve, summary):
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(ex.curve_results(curve, vars(args), OPTIMUM), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
