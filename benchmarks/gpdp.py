#!/usr/bin/env python
"""GPDP converged: the paper's Fig. 1 baseline, run to a stated tolerance over seeds.

    python benchmarks/gpdp.py                                  # 10 seeds, the defaults
    python benchmarks/gpdp.py --seeds 2 --states 100 --json out.json
    python benchmarks/gpdp.py --tol 1e-3 --train-sweeps none   # the old criterion

GPDP (``torchgpvi.baselines.gpdp.run_gpdp``): GP^d fitted once on one random transition from
each of ``--states`` uniform states, GP^v on those states; value iteration with the agent's
guarded backup, GP^v's hyperparameters refitted every 25 sweeps during the first
``--train-sweeps`` and then kept, until the largest target change of a sweep is below ``--tol``
of the largest target (or ``--max-sweeps``). Each run prints its sweeps, whether it converged,
the bound ``gamma / (1 - gamma) x change`` on its distance to the fixed point (for a
contracting backup) and the evaluation error of its greedy policy; then the median and
quartiles over seeds. Seeds run in parallel processes (``--jobs``), one
torch thread each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import header, machine, write_json
from torchgpvi.evaluation import PENDULUM_OPTIMUM


def main(argv: list[str] | None = None) -> dict:
    from scripts.docs_blocks.pendulum import gpdp_report
    from torchgpvi._parallel import add_backend_arguments, use_backend_from
    from torchgpvi.baselines.gpdp import gpdp_results, run_gpdp_seeds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--states", type=int, default=400)
    ap.add_argument("--max-sweeps", type=int, default=3000)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument(
        "--train-sweeps", default="300", help="GP^v refitted during these first sweeps (none: all)"
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    add_backend_arguments(ap)
    a = ap.parse_args(argv)
    use_backend_from(a)
    if a.seeds < 1 or a.states < 2 or a.max_sweeps < 1 or not a.tol > 0:
        ap.error("--seeds >= 1, --states >= 2, --max-sweeps >= 1 and --tol > 0")
    train_sweeps = None if a.train_sweeps.lower() == "none" else int(a.train_sweeps)
    kwargs = {
        "n_states": a.states,
        "max_sweeps": a.max_sweeps,
        "tol": a.tol,
        "train_sweeps": train_sweeps,
    }
    torch.set_num_threads(1)
    print(header("benchmarks/gpdp.py: GPDP run to a tolerance", machine("cpu")))
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    summary = run_gpdp_seeds(
        seeds,
        jobs=a.jobs,
        quiet=True,  # divergences are in each run's figures
        on_run=lambda r: print(
            f"  seed {r.seed}: {r.eval_error / PENDULUM_OPTIMUM:.3f} x, {r.sweeps} sweeps"
        ),
        **kwargs,
    )
    data = gpdp_results(summary, vars(a), PENDULUM_OPTIMUM)
    print(gpdp_report(data["runs"], PENDULUM_OPTIMUM))
    if a.json:
        write_json(a.json, data)
        print(f"wrote {a.json}")
    return data


if __name__ == "__main__":
    main()
