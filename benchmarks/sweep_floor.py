#!/usr/bin/env python
"""The floor of a backup sweep on this CPU: how few eq. 8 terms any cutoff can keep, and what
those terms alone cost.

    python benchmarks/sweep_floor.py --json docs/data/sweep_floor.json

A sweep's expected value is ``E[V(s')] = sum_j alpha_j E[k(s', x_j)]`` over GP^v's support
points ``x_j`` and their periodic images, for every (support state, action) Gaussian ``s'``:
one ``exp`` per term. A method that drops terms (a Mahalanobis cutoff, a neighbour search,
fewer images) can promise a bound on what it drops only through ``|alpha_j| E[k]`` per term.
So for each Gaussian the most terms any such method may drop, keeping every ``Q`` within
``--tolerance`` of the largest ``|Q|``, are its smallest ``|alpha_j| E[k]`` terms up to that
budget (sorted, cumulated). This script counts them exactly, on the benchmark scenarios of
``benchmarks/run.py`` (``torchgpvi.testing.scenario_agent``) and on the main job's models
after ``--learned-episodes`` episodes. It then prices the kept terms at this machine's cost of
one float64 ``exp``, matrix-product column and matrix-vector term (each measured on a block
that stays in cache, one thread). That is a lower bound on the sweep of any term-dropping
method; the sweep's other work (GP^d's moments, the expected reward, the max) comes on top.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import header, machine, measure, table, write_json
from torchgpvi.gp import moments
from torchgpvi.testing import scenario_agent


def kept_terms(agent, tolerance: float, rows: int = 512) -> tuple[int, int]:
    """``(kept, total)`` eq. 8 terms of one sweep of ``agent`` under the best cutoff whose
    bound keeps each ``Q`` within ``tolerance x max |Q|``; GP^v's own number of images."""
    qf = agent.q_function
    states, actions = agent.value.inputs, agent.action_grid
    with torch.no_grad():
        q = qf.backup(states, actions).q
        budget = tolerance * q.abs().max()
        mu, var = qf.next_state.support_grid(agent.value, actions)
        d = mu.shape[-1]
        mu, var = mu.reshape(-1, d), var.reshape(-1, d)
        fv = agent.value.gp.factor()
        per = fv.kernel_kwargs
        f = fv.support_features(per["n_images"])
        A = moments.query_features(
            mu, var, f, fv.lengthscale, fv.outputscale, per["periodic"], per["period"]
        )
        w = (agent.config.gamma * fv.alpha[0].abs()).repeat(f.images)  # K n
        kept = 0
        for i in range(0, A.shape[1], rows):
            t = torch.exp(A[:, i : i + rows] @ f.Bt)[0] * w  # rows x K n: |gamma alpha_j| E[k]
            c = t.sort(dim=1).values.cumsum(dim=1)
            kept += int((c > budget).sum())
        return kept, A.shape[1] * w.numel()


def unit_costs(reps: int) -> dict[str, float]:
    """Nanoseconds per term of ``exp``, of a ``q x 7`` by ``7 x N`` product (the product form's
    exponents) and of a matrix-vector product, float64, on a 2 MB block (in cache)."""
    n = 1 << 18
    x = -torch.rand(512, n // 512, dtype=torch.float64) * 20
    out = torch.empty_like(x)
    a = torch.randn(512, 7, dtype=torch.float64)
    b = torch.randn(7, n // 512, dtype=torch.float64)
    v = torch.randn(n // 512, dtype=torch.float64)
    ns = 1e9 / n
    return {
        "exp": ns * measure(lambda: torch.exp(x, out=out), reps).median,
        "product": ns * measure(lambda: torch.matmul(a, b, out=out), reps).median,
        "matvec": ns * measure(lambda: torch.mv(x, v), reps).median,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tolerance", type=float, default=1e-6)
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--learned-episodes", type=int, default=10, help="0: skip the main job")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    info = machine("cpu")
    print(header("benchmarks/sweep_floor.py: the fewest eq. 8 terms and their cost", info))
    cost = unit_costs(a.reps)
    print(
        f"per float64 term, in cache: exp {cost['exp']:.3f} ns, exponent product "
        f"{cost['product']:.3f} ns, matrix-vector {cost['matvec']:.3f} ns"
    )
    cases = [
        ("paper's pendulum sizes", scenario_agent(110, 140, 41, seed=0)[0], 2.0),
        ("paper's 0.25 s case", scenario_agent(100, 69, 41, seed=0)[0], None),
        ("1,000 x 1,000", scenario_agent(1000, 1000, 41, seed=0)[0], 50.0),
    ]
    if a.learned_episodes:
        import sys
        from pathlib import Path

        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
        from benchmarks.run import learned_agent

        main_job = learned_agent(a.learned_episodes, 0, torch.device("cpu"))
        cases.append((f"main job after {a.learned_episodes} episodes", main_job, None))
    rows, figures = [], {"unit_ns": cost, "tolerance": a.tolerance, "cases": {}}
    per_term = cost["exp"] + cost["product"] + cost["matvec"]
    for name, agent, target in cases:
        kept, total = kept_terms(agent, a.tolerance)
        exp_ms, all_ms = 1e-6 * kept * cost["exp"], 1e-6 * kept * per_term
        size = f"{len(agent.value)} x {agent.action_grid.shape[0]} x {len(agent.dynamics)}"
        rows.append(
            [
                name,
                size,
                f"{total / 1e6:.2f} M",
                f"{100 * kept / total:.1f} %",
                f"{exp_ms:.2f}",
                f"{all_ms:.2f}",
                "-" if target is None else f"{target:g}",
            ]
        )
        figures["cases"][name] = {
            "size": size,
            "terms": total,
            "kept": kept,
            "exp_floor_ms": exp_ms,
            "floor_ms": all_ms,
            "target_ms": target,
        }
    heads = ["sweep", "size", "terms", "kept", "exp floor ms", "floor ms", "target ms"]
    print(table(heads, rows))
    print(
        f"kept: the fewest terms any cutoff with a bound may keep (each Q within "
        f"{a.tolerance:g} of max |Q|); floor: the kept terms' exp + product + matrix-vector"
    )
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "figures": figures})
        print(f"wrote {a.json}")
    return figures


if __name__ == "__main__":
    main()
