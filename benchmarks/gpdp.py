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

import torch

from torchgpvi._bench import header, machine, table, write_json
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
    from torchgpvi._parallel import parallel_map
    from torchgpvi.baselines.gpdp import GPDPRun, summarize_gpdp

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
    a = ap.parse_args(argv)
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
    print(
        table(
            ["seed", "error", "x optimum", "sweeps", "converged", "bound", "s"],
            [
                [
                    r["seed"],
                    f"{r['eval_error']:.1f}",
                    f"{r['ratio']:.3f}",
                    r["sweeps"],
                    "yes" if r["converged"] else "no",
                    f"{r['error_bound']:.1e}",
                    f"{r['seconds']:.0f}",
                ]
                for r in rows
            ],
        )
    )
    runs = [
        GPDPRun(**{k: v for k, v in r.items() if k != "ratio"}, eval_states=None)  # type: ignore[arg-type]
        for r in rows
    ]
    s = summarize_gpdp(runs)
    conv = sum(r["converged"] for r in rows)
    print(
        f"\nmedian {s.median:.1f} ({s.median / PENDULUM_OPTIMUM:.3f} x the optimum "
        f"{PENDULUM_OPTIMUM:.1f}), quartiles {s.q25:.1f} .. {s.q75:.1f} "
        f"({s.q25 / PENDULUM_OPTIMUM:.3f} .. {s.q75 / PENDULUM_OPTIMUM:.3f} x); "
        f"{conv} of {len(rows)} converged"
    )
    summary = {
        "median": s.median,
        "q25": s.q25,
        "q75": s.q75,
        "optimum": PENDULUM_OPTIMUM,
        "converged": conv,
    }
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "runs": rows, "summary": summary})
        print(f"wrote {a.json}")
    return {"runs": rows, "summary": summary}


if __name__ == "__main__":
    main()
