#!/usr/bin/env python
"""Do converged values learn faster? Converging GP^v's values to the models learned so far.

    python benchmarks/value_convergence.py                       # seeds 0-3, episodes 2-4
    python benchmarks/value_convergence.py --seeds 1 --episodes 1 --sweeps 5

The deterministic pendulum preset learns for each episode count; then, on those models held
fixed, the values are converged in three ways and the greedy policy is evaluated after each
(the evaluation run of ``torchgpvi.evaluation``; ratios to the optimum):

* ``as learned``: today's one sweep per transition;
* ``+N sweeps``: ``N`` more guarded sweeps (``agent.sweep``);
* ``policy iteration``: four rounds of greedy actions over the grid and exact policy evaluation
  (``QFunction.evaluate_policy``: the solve of ``(I - gamma W_pi K^-1) y = R_pi``); the largest
  spectral radius of ``gamma W_pi K^-1`` met is reported: at or above 1 the solution is not the
  limit of any backup, and the values are projected onto the guard's bounds.

Seeds run in parallel processes (``--jobs``), one torch thread each.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import header, machine, table, write_json
from torchgpvi.evaluation import PENDULUM_OPTIMUM, pendulum_evaluator


def _converge(seed: int, episodes: list[int], sweeps: list[int]) -> list[dict[str, float]]:
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # divergence warnings are counted by the guard
    agent = pendulum_agent(seed, background=False)
    env = PaperPendulum()
    out, done = [], 0
    qf, value = agent.q_function, agent.value
    for ep in episodes:
        train(env, agent, ep - done, seed=seed if done == 0 else None)
        done = ep
        saved = value.targets.clone()

        def ratio() -> float:
            return pendulum_evaluator(agent)[0] / PENDULUM_OPTIMUM

        row = {"seed": seed, "episode": ep, "as learned": ratio()}
        for n in sweeps:
            value.set_targets(saved)
            for _ in range(n):
                agent.sweep()
            row[f"+{n} sweeps"] = ratio()
        value.set_targets(saved)
        radius = 0.0
        with torch.no_grad():
            for _ in range(4):
                actions = qf.backup(value.inputs, agent.action_grid).actions
                pe = qf.evaluate_policy(actions)
                radius = max(radius, float(pe.radius))
                y = pe.values.clamp(agent.guard.low, agent.guard.high)
                value.set_targets(y.unsqueeze(-1))
        row["policy iteration"] = ratio()
        row["radius"] = radius
        value.set_targets(saved)
        out.append(row)
    agent.close()
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--episodes", default="2,3,4", help="episode counts, comma-separated")
    ap.add_argument("--sweeps", default="20,100", help="extra sweeps, comma-separated")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    episodes = sorted(int(x) for x in a.episodes.split(","))
    sweeps = [int(x) for x in a.sweeps.split(",")]
    if a.seeds < 1 or episodes[0] < 1 or min(sweeps) < 1:
        ap.error("--seeds, --episodes and --sweeps must be >= 1")
    info = machine("cpu")
    print(header("benchmarks/value_convergence.py: converged values on frozen models", info))
    with ProcessPoolExecutor(a.jobs) as pool:
        parts = pool.map(_converge, range(a.seeds), [episodes] * a.seeds, [sweeps] * a.seeds)
        rows = [r for part in parts for r in part]
    cols = ["as learned", *(f"+{n} sweeps" for n in sweeps), "policy iteration"]
    print(
        table(
            ["seed", "episode", *cols, "radius"],
            [
                [r["seed"], r["episode"], *(f"{r[c]:.3f}" for c in cols), f"{r['radius']:.2f}"]
                for r in rows
            ],
        )
    )
    summary = []
    for ep in episodes:
        sel = [r for r in rows if r["episode"] == ep]
        summary.append(
            [ep, *(f"{statistics.median(r[c] for r in sel):.3f}" for c in cols)]
            + [f"{sum(r['radius'] >= 1 for r in sel)} of {len(sel)}"]
        )
    print()
    print(table(["episode", *(f"median {c}" for c in cols), "radius >= 1"], summary))
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "rows": rows})
        print(f"wrote {a.json}")
    return {"rows": rows}


if __name__ == "__main__":
    main()
