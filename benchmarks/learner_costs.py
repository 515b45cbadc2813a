#!/usr/bin/env python
"""What the learner's work per transition costs at the pendulum preset's budgets: one sweep, one
deterministic ``observe`` (add or project, GP^v addition, one sweep), one hyperparameter round
of each GP, on one torch thread.

    python benchmarks/learner_costs.py                        # 5 episodes fill the sets
    python benchmarks/learner_costs.py --episodes 0 --reps 2  # a smoke run

The sum over ``training.every`` transitions, against the control period, says whether a learner
that did the deterministic mode's work per transition could keep up (at 10 Hz it has 100 ms per
transition); the real-time learner merges rounds that fall due while one runs
(``torchgpvi.learning``). Needs the CPU to itself.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import header, machine, table, write_json
from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout


def _times(fn: Callable[[], object], reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(1e3 * (time.perf_counter() - t0))
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5, help="episodes that fill the sets")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions of each")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.reps < 1 or a.episodes < 0:
        ap.error("--reps must be >= 1 and --episodes >= 0")
    torch.set_num_threads(1)
    info = machine("cpu")
    print(header("benchmarks/learner_costs.py: the learner's work per transition", info))
    env = PaperPendulum()
    agent = pendulum_agent(a.seed, background=False)
    for ep in range(a.episodes):
        rollout(env, agent.act, learner=agent, seed=a.seed if ep == 0 else None)
    s = np.array([0.1, 0.2])
    act = agent.act(s, explore=False)
    s1 = np.array([0.12, 0.25])
    work: dict[str, Callable[[], object]] = {
        "sweep": agent.sweep,
        "observe (deterministic, one sweep)": lambda: agent.observe(s, act, s1),
    }
    for name, tr in agent.hyper.trainers.items():
        work[f"hyperparameter round, {name}"] = tr.step
    every = agent.config.training.every
    out: dict = {"sizes": {"dynamics": len(agent.dynamics), "value": len(agent.value)}}
    rows, med = [], {}
    for name, fn in work.items():
        x = np.asarray(_times(fn, a.reps))
        med[name] = float(np.median(x))
        out[name] = {"median_ms": med[name], "max_ms": float(x.max()), "reps": a.reps}
        rows.append([name, f"{med[name]:.1f}", f"{x.max():.1f}", a.reps])
    rounds = sum(v for k, v in med.items() if k.startswith("hyperparameter round"))
    per = med["observe (deterministic, one sweep)"] + rounds / every
    out["per_transition_ms"] = per
    out["train_every"] = every
    sizes = out["sizes"]
    print(f"|D^d| {sizes['dynamics']}, |D^v| {sizes['value']}, rounds every {every} transitions\n")
    print(table(["work", "median ms", "max ms", "reps"], rows))
    print(f"per transition (observe + both rounds / {every}): {per:.0f} ms")
    if a.json:
        write_json(a.json, {"machine": info, "args": vars(a), **out})
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
