#!/usr/bin/env python
"""Learning curve of the agent on the paper's pendulum: seeds x episodes, printed as a table.

    python benchmarks/learning_curve.py                    # 10 seeds x 10 episodes, grid actions
    python benchmarks/learning_curve.py --action-selection gradient --json out.json

Per episode: median and quartiles of the evaluation error over seeds, the median's ratio to the
optimum (112.353, finite-horizon DP), and the median support-set sizes. Seeds run in parallel
processes (``--jobs``), one torch thread each.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

OPTIMUM = 112.353


def one_seed(job: tuple[int, int, str, dict]) -> list[dict]:
    seed, episodes, selection, overrides = job
    import torch

    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    torch.set_num_threads(1)
    agent = pendulum_agent(seed, action_selection=selection, **overrides)

    def evaluate(ag):
        res = evaluate_pendulum(lambda s: ag.act(s, explore=False))
        return res.error, res.states

    records = train(PaperPendulum(), agent, episodes, evaluate=evaluate, seed=seed)
    return [r.as_dict() for r in records]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, default=10)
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
    args = p.parse_args(argv)
    overrides = {}
    for kv in args.set:
        k, v = kv.split("=", 1)
        overrides[k] = json.loads(v)
    jobs = [(s, args.episodes, args.action_selection, overrides) for s in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        runs = list(pool.map(one_seed, jobs))
    err = np.array([[r["eval_error"] for r in run] for run in runs])  # seeds x episodes
    nd = np.array([[r["n_dynamics"] for r in run] for run in runs])
    nv = np.array([[r["n_value"] for r in run] for run in runs])
    ms = np.array([[r["mean_step_ms"] for r in run] for run in runs])
    print(
        f"pendulum learning curve: {args.seeds} seeds, action selection {args.action_selection}, "
        f"overrides {overrides or 'none'}; optimum {OPTIMUM}"
    )
    print(
        f"{'ep':>3} {'q25':>8} {'median':>8} {'q75':>8} {'median/opt':>10} {'balanced':>8} "
        f"{'|D^d|':>6} {'|D^v|':>6} {'ms/step':>8}"
    )
    for e in range(args.episodes):
        q25, med, q75 = np.percentile(err[:, e], [25, 50, 75])
        bal = int(np.sum(err[:, e] <= 1.25 * OPTIMUM))
        print(
            f"{e + 1:>3} {q25:8.1f} {med:8.1f} {q75:8.1f} {med / OPTIMUM:10.3f} "
            f"{bal:>5}/{args.seeds:<2} {np.median(nd[:, e]):6.0f} {np.median(nv[:, e]):6.0f} "
            f"{np.median(ms[:, e]):8.1f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"optimum": OPTIMUM, "args": vars(args), "runs": runs}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
