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
import dataclasses

import numpy as np
import torch

from torchgpvi._bench import header, machine, write_json
from torchgpvi.evaluation import PENDULUM_OPTIMUM


def _run(seed: int, kwargs: dict) -> dict:
    import warnings

    from torchgpvi.baselines.gpdp import run_gpdp

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # divergences are counted below
    r = run_gpdp(seed, **kwargs)
    out = {k: v for k, v in dataclasses.asdict(r).items() if k != "eval_states"}
    out["ratio"] = r.eval_error / PENDULUM_OPTIMUM
    return out


def main(argv: list[str] | None = None) -> dict:
    from torchgpvi._parallel import add_backend_arguments, parallel_map, use_backend_from
    from torchgpvi.experiments.doc_blocks import gpdp_report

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
    info = machine("cpu")
    print(header("benchmarks/gpdp.py: GPDP run to a tolerance", info))
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    rows = parallel_map(
        _run,
        [((s, kwargs), {}) for s in seeds],
        a.jobs,
        lambda r: print(f"  seed {r['seed']}: {r['ratio']:.3f} x, {r['sweeps']} sweeps"),
    )
    print(gpdp_report(rows, PENDULUM_OPTIMUM))
    errors = np.array([r["eval_error"] for r in rows])
    q25, med, q75 = (float(x) for x in np.percentile(errors, [25, 50, 75]))
    conv = sum(r["converged"] for r in rows)
    summary = {
        "median": med,
        "q25": q25,
        "q75": q75,
        "optimum": PENDULUM_OPTIMUM,
        "converged": conv,
    }
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "runs": rows, "summary": summary})
        print(f"wrote {a.json}")
    return {"runs": rows, "summary": summary}


if __name__ == "__main__":
    main()
