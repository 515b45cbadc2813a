#!/usr/bin/env python
"""How long ``act`` takes after a gap, with no learner and no control loop: what the machine
does to a 10 Hz controller's one call per tick.

    python benchmarks/act_gap.py                  # 5 episodes to fill the sets, 200 calls per row
    python benchmarks/act_gap.py --calls 40 --json out.json   # a smoke run

One deterministic pendulum agent (the preset's budgets, sets filled by ``--episodes`` episodes;
no learner process) answers ``act`` on random states; before each timed call it does one of:
nothing (back to back), a busy-wait of 1, 10 or 90 ms in pure Python, a 90 ms busy loop of
small torch operations, or a 90 ms sleep. Needs the CPU to itself. On this project's 2-core VM
the call slows with the time since the previous one whatever the core did meanwhile
(``docs/performance.md``), which bounds what the real-time loop's warm-up and spin can do.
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


def _spin(seconds: float) -> Callable[[], None]:
    def gap() -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass

    return gap


def _torch_spin(seconds: float) -> Callable[[], None]:
    x = torch.zeros(100, dtype=torch.float64)

    def gap() -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            x.add_(1.0)

    return gap


GAPS: dict[str, Callable[[], None]] = {
    "back to back": lambda: None,
    "busy-wait 1 ms": _spin(0.001),
    "busy-wait 10 ms": _spin(0.010),
    "busy-wait 90 ms": _spin(0.090),
    "torch ops 90 ms": _torch_spin(0.090),
    "sleep 90 ms": lambda: time.sleep(0.090),
}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5, help="episodes that fill the sets")
    ap.add_argument("--calls", type=int, default=200, help="timed calls per gap")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.calls < 2 or a.episodes < 0:
        ap.error("--calls must be >= 2 and --episodes >= 0")
    torch.set_num_threads(1)
    info = machine("cpu")
    print(header("benchmarks/act_gap.py: act after a gap (no learner)", info))
    env = PaperPendulum()
    agent = pendulum_agent(a.seed, background=False)
    for ep in range(a.episodes):
        rollout(env, agent.act, learner=agent, seed=a.seed if ep == 0 else None)
    rng = np.random.default_rng(a.seed)
    states = rng.uniform([-np.pi, -7.0], [np.pi, 7.0], size=(a.calls, 2))
    out, rows = {}, []
    for name, gap in GAPS.items():
        ms = []
        for s in states:
            gap()
            t0 = time.perf_counter()
            agent.act(s, explore=False)
            ms.append(1e3 * (time.perf_counter() - t0))
        x = np.asarray(ms)
        fig = {"calls": int(x.size), "p50": float(np.percentile(x, 50))}
        fig.update(p99=float(np.percentile(x, 99)), max=float(x.max()))
        out[name] = fig
        row = [name, fig["calls"], f"{fig['p50']:.2f}", f"{fig['p99']:.2f}"]
        rows.append([*row, f"{x.max():.1f}"])
    print(f"|D^d| {len(agent.dynamics)}, |D^v| {len(agent.value)}, greedy act (no exploration)\n")
    print(table(["before each call", "calls", "act p50 ms", "p99 ms", "max ms"], rows))
    base = out["back to back"]["p50"]
    for name, fig in out.items():
        print(f"act p50 {name} / back to back: {fig['p50'] / base:.2f}")
    if a.json:
        sizes = {"dynamics": len(agent.dynamics), "value": len(agent.value)}
        write_json(a.json, {"machine": info, "args": vars(a), "sizes": sizes, "gaps": out})
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
