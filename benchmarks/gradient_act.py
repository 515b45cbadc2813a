#!/usr/bin/env python
"""What gradient action selection buys and costs in ``act``: the grid argmax against the argmax
moved to its parabola's vertex and refined by projected gradient ascent on ``Q``.

    python benchmarks/gradient_act.py --json docs/data/gradient_act.json
    python benchmarks/gradient_act.py --states 10 --episodes 1   # a smoke run

A deterministic pendulum agent learns ``--episodes`` episodes (the preset's settings, no learner
process), then ``act(s, explore=False)`` answers ``--states`` random states per row. Each row
gives the call's median and p99 time and the gap of its action's ``Q(s, a)`` to the best
``Q`` on a 2,001-point action grid (the reference optimum on the interval), for the preset's
41-point grid and for a coarse 5-point grid, at 0 (the grid argmax), 1, 3 and 20 gradient steps.
Needs the CPU to itself for the times.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import header, machine, table, write_json
from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout

STEPS = (0, 1, 3, 20)
"""Gradient steps per row (0: ``selection="grid"``)."""


def rows_for(agent, states: np.ndarray, opt: np.ndarray, n_actions: int) -> list[dict]:
    """One row per gradient-step count for ``agent`` (already learned)."""
    out = []
    for steps in STEPS:
        sel = "grid" if steps == 0 else "gradient"
        ag = type(agent).from_payload(_payload(agent, sel, max(steps, 1)))
        ag.act(states[0], explore=False)  # warm
        times, gaps = [], []
        for s, best in zip(states, opt):
            t0 = time.perf_counter()
            a = ag.act(s, explore=False)
            times.append(time.perf_counter() - t0)
            st = torch.as_tensor(s, dtype=torch.float64).unsqueeze(0)
            at = torch.as_tensor(a, dtype=torch.float64).reshape(1, 1)
            with torch.no_grad():
                gaps.append(best - float(ag.q_function(st, at)[0][0]))
        out.append(
            {
                "grid_points": n_actions,
                "gradient_steps": steps,
                "act_ms_median": 1e3 * float(np.median(times)),
                "act_ms_p99": 1e3 * float(np.percentile(times, 99)),
                "q_gap_mean": float(np.mean(gaps)),
                "q_gap_max": float(np.max(gaps)),
            }
        )
    return out


def _payload(agent, selection: str, steps: int) -> dict:
    from torchgpvi import checkpoint

    ck = checkpoint.payload(agent)
    ck["config"]["actions"] = {
        **ck["config"]["actions"],
        "selection": selection,
        "gradient_steps": steps,
    }
    return ck


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=5, help="learning episodes first")
    p.add_argument("--states", type=int, default=100, help="random states per row")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the rows here")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(a.seed)
    states = rng.uniform([-np.pi, -7.0], [np.pi, 7.0], (a.states, 2))
    fine = torch.linspace(-5.0, 5.0, 2001, dtype=torch.float64).unsqueeze(-1)
    rows = []
    for n_actions in (41, 5):
        agent = pendulum_agent(a.seed, background=False, n_actions=n_actions)
        env = PaperPendulum()
        for ep in range(a.episodes):
            rollout(env, agent.act, learner=agent, seed=a.seed if ep == 0 else None)
        with torch.no_grad():
            opt = np.array(
                [
                    float(agent.q_function(torch.as_tensor(s).unsqueeze(0), fine)[0].max())
                    for s in states
                ]
            )
        rows += rows_for(agent, states, opt, n_actions)
    info = machine("cpu")
    print(header("benchmarks/gradient_act.py: act time and Q gap to a 2,001-point grid", info))
    print(
        table(
            ["grid", "gradient steps", "act ms median", "act ms p99", "Q gap mean", "Q gap max"],
            [
                [
                    r["grid_points"],
                    r["gradient_steps"] or "- (grid)",
                    f"{r['act_ms_median']:.2f}",
                    f"{r['act_ms_p99']:.2f}",
                    f"{r['q_gap_mean']:.2e}",
                    f"{r['q_gap_max']:.2e}",
                ]
                for r in rows
            ],
        )
    )
    result = {"settings": vars(a), "machine": info, "rows": rows}
    if a.json:
        write_json(a.json, result)
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
