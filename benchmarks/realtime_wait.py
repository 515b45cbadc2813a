#!/usr/bin/env python
"""How the real-time loop waits for a tick, side by side: plain sleep, busy-wait, a discarded
greedy warm-up act before each tick (with sleep or with a busy-wait), and warm-up acts repeated
through a 10 or 20 ms window (``keep_warm``).

    python benchmarks/realtime_wait.py                     # 4 rounds x 6 modes, seed 0, 10 Hz
    python benchmarks/realtime_wait.py --rounds 1 --json out.json   # a smoke run

One real-time agent (the pendulum preset: background learner, budgets) learns through all
episodes; the modes take turns episode by episode (round-robin, so drift in the learner's state
or the machine's load affects every mode alike), after ``--warmup-episodes`` episodes that fill
the support sets. Per mode: act, observe and adoption latencies (p50 / p99 / max over all its
ticks) and missed deadlines. Needs the CPU to itself: the agent uses one core, its learner
process the other.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import header, machine, table, write_json
from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.realtime import run_realtime

MODES: dict[str, dict] = {  # name -> run_realtime's waiting arguments
    "sleep": {"warmup": None, "spin": 0.0},
    "spin 5 ms": {"warmup": None, "spin": 0.005},
    "warm-up + sleep": {"warmup": 0.005, "spin": 0.0},
    "warm-up + spin 5 ms": {"warmup": 0.005, "spin": 0.005},
    "keep warm 10 ms + spin": {"warmup": 0.010, "spin": 0.005, "keep_warm": True},
    "keep warm 20 ms + spin": {"warmup": 0.020, "spin": 0.005, "keep_warm": True},
}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4, help="episodes per mode")
    ap.add_argument("--warmup-episodes", type=int, default=5, help="episodes before timing")
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--steps", type=int, default=None, help="ticks per episode (default: 50)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.warmup_episodes < 0:
        ap.error("--rounds must be >= 1 and --warmup-episodes >= 0")
    torch.set_num_threads(1)
    info = machine("cpu")
    print(header("benchmarks/realtime_wait.py: how the real-time loop waits", info))
    env = PaperPendulum()
    lat = {m: {"act": [], "observe": [], "adopt": [], "missed": 0} for m in MODES}
    with pendulum_agent(a.seed, background=True) as agent:
        for ep in range(a.warmup_episodes):
            run_realtime(env, agent, a.hz, max_steps=a.steps, seed=a.seed if ep == 0 else None)
            agent.wait_learning()
        for r in range(a.rounds):
            for mode, kw in MODES.items():
                ep = run_realtime(env, agent, a.hz, max_steps=a.steps, seed=a.seed, **kw)
                agent.wait_learning()
                d = lat[mode]
                d["act"] += ep.act_ms.tolist()
                d["observe"] += ep.observe_ms.tolist()
                d["adopt"] += ep.adopt_ms.tolist()
                d["missed"] += ep.missed_deadlines
                print(
                    f"round {r + 1} {mode:<30s} act p50/p99 "
                    f"{np.percentile(ep.act_ms, 50):.2f}/{np.percentile(ep.act_ms, 99):.2f} ms",
                    flush=True,
                )
    rows, out = [], {}
    for mode, d in lat.items():
        act, obs, adp = (np.asarray(d[k]) for k in ("act", "observe", "adopt"))
        fig = {
            "ticks": int(act.size),
            **{f"act_ms_p{q}": float(np.percentile(act, q)) for q in (50, 99)},
            "act_ms_max": float(act.max()),
            **{f"observe_ms_p{q}": float(np.percentile(obs, q)) for q in (50, 99)},
            "observe_ms_max": float(obs.max()),
            **{f"adopt_ms_p{q}": float(np.percentile(adp, q)) for q in (50, 99)},
            "missed_deadlines": d["missed"],
        }
        out[mode] = fig
        rows.append(
            [
                mode,
                fig["ticks"],
                f"{fig['act_ms_p50']:.2f} / {fig['act_ms_p99']:.2f} / {fig['act_ms_max']:.1f}",
                f"{fig['observe_ms_p50']:.2f} / {fig['observe_ms_p99']:.2f} / "
                f"{fig['observe_ms_max']:.1f}",
                f"{fig['adopt_ms_p50']:.2f} / {fig['adopt_ms_p99']:.2f}",
                fig["missed_deadlines"],
            ]
        )
    print()
    heads = ["wait", "ticks", "act p50/p99/max ms", "observe p50/p99/max ms", "adopt p50/p99"]
    print(table([*heads, "missed"], rows))
    base = out["sleep"]["act_ms_p99"]
    for mode, fig in out.items():
        print(f"act p99 {mode} / sleep: {fig['act_ms_p99'] / base:.2f}")
    if a.json:
        write_json(a.json, {"machine": info, "args": vars(a), "modes": out})
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
