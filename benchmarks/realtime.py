#!/usr/bin/env python
"""The real-time agent on the paper's pendulum at 10 Hz of wall time: latencies, deadlines,
learner sweeps, value age, sizes and memory per episode, and the learning curve over seeds.

    python benchmarks/realtime.py                          # seed 0, 50 episodes at 10 Hz
    python benchmarks/realtime.py --seeds 10 --episodes 20 --json rt.json   # the curve
    python benchmarks/realtime.py --deterministic          # the synchronous agent, same clock

Each episode runs :func:`torchgpvi.realtime.run_realtime` (50 ticks); between episodes the
script waits for the learner (``wait_learning``: the pendulum is reset then) and evaluates the
greedy policy (:func:`torchgpvi.evaluation.pendulum_evaluator`, not on the clock). Seeds run one
after another: a real-time measurement needs the CPU to itself (the agent uses one core, its
learner process the other). Prints one line per episode and, at the end, the per-episode
medians over seeds and the overall latency figures; ``--json`` writes everything.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import machine, rss_mb
from scripts.docs_blocks.timing import realtime_text
from torchgpvi.envs import PaperPendulum
from torchgpvi.evaluation import PENDULUM_OPTIMUM, pendulum_evaluator
from torchgpvi.presets import pendulum_agent
from torchgpvi.realtime import run_realtime


def run_seed(seed: int, episodes: int, hz: float, background: bool, **overrides) -> list[dict]:
    """``episodes`` real-time episodes of one seed; one record per episode."""
    env = PaperPendulum()
    rows = []
    with pendulum_agent(seed, background=background, **overrides) as agent:
        for ep in range(1, episodes + 1):
            t0 = time.perf_counter()
            res = run_realtime(
                env, agent, hz, seed=seed if ep == 1 else None, start_learner=background
            )
            wall = time.perf_counter() - t0
            agent.wait_learning()
            err, _ = pendulum_evaluator(agent)
            row = {
                "seed": seed,
                "episode": ep,
                "eval_error": err,
                **res.summary(),
                "episode_s": wall,
                "n_dynamics": len(agent.dynamics),
                "n_value": len(agent.value),
                "sweep_ms": agent.learner_stats.sweep_ms,
                "rss_mb": rss_mb(),
                "act_ms": res.act_ms.tolist(),
                "observe_ms": res.observe_ms.tolist(),
                "adopt_ms": res.adopt_ms.tolist(),
            }
            rows.append(row)
            print(
                f"seed {seed} ep {ep:3d}: error {err:7.1f} ({err / PENDULUM_OPTIMUM:.3f}x)  "
                f"act p50/p99 {row['act_ms_p50']:.2f}/{row['act_ms_p99']:.2f} ms  "
                f"observe p50/p99 {row['observe_ms_p50']:.2f}/{row['observe_ms_p99']:.2f} ms  "
                f"adopt p99 {row['adopt_ms_p99']:.2f} ms  "
                f"missed {row['missed_deadlines']}  sweeps/step {row['sweeps_per_step']:.1f}  "
                f"age p50 {row['value_age_ms_p50']:.0f} ms  |D^d| {row['n_dynamics']} "
                f"|D^v| {row['n_value']}  sweep {row['sweep_ms']:.1f} ms  RSS {row['rss_mb']:.0f}",
                flush=True,
            )
    return rows


def summarise(rows: list[dict], episodes: int) -> tuple[list[dict], dict]:
    """Per-episode medians over seeds, and the overall latency figures."""
    per = []
    for ep in range(1, episodes + 1):
        rs = [r for r in rows if r["episode"] == ep]
        e = np.array([r["eval_error"] for r in rs])
        per.append(
            {
                "episode": ep,
                "median_error": float(np.median(e)),
                "median_ratio": float(np.median(e) / PENDULUM_OPTIMUM),
                "within_1_10": int((e <= 1.10 * PENDULUM_OPTIMUM).sum()),
                "seeds": len(rs),
                "sweeps_per_step": float(np.median([r["sweeps_per_step"] for r in rs])),
                "n_dynamics": float(np.median([r["n_dynamics"] for r in rs])),
                "n_value": float(np.median([r["n_value"] for r in rs])),
            }
        )
    act = np.concatenate([r["act_ms"] for r in rows])
    obs = np.concatenate([r["observe_ms"] for r in rows])
    adp = np.concatenate([r["adopt_ms"] for r in rows])
    all_e = np.array([r["eval_error"] for r in rows if r["episode"] >= 5])
    overall = {
        "steps": int(act.size),
        "act_ms_p50": float(np.percentile(act, 50)),
        "act_ms_p99": float(np.percentile(act, 99)),
        "act_ms_max": float(act.max()),
        "observe_ms_p50": float(np.percentile(obs, 50)),
        "observe_ms_p99": float(np.percentile(obs, 99)),
        "observe_ms_max": float(obs.max()),
        "adopt_ms_p50": float(np.percentile(adp, 50)),
        "adopt_ms_p99": float(np.percentile(adp, 99)),
        "adopt_ms_max": float(adp.max()),
        "missed_deadlines": int(sum(r["missed_deadlines"] for r in rows)),
        "sweeps_per_step_median": float(np.median([r["sweeps_per_step"] for r in rows])),
        "fraction_within_1_10_from_ep5": float((all_e <= 1.10 * PENDULUM_OPTIMUM).mean())
        if all_e.size
        else float("nan"),
    }
    return per, overall


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds 0 .. SEEDS-1, one after another")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--hz", type=float, default=10.0, help="control rate (ticks per second)")
    p.add_argument(
        "--deterministic", action="store_true", help="the synchronous agent on the same clock"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="an agent setting"
    )
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.seeds < 1 or args.episodes < 1 or args.first_seed < 0:
        p.error("--seeds and --episodes must be >= 1, --first-seed >= 0")
    torch.set_num_threads(1)
    overrides = {}
    for kv in args.set:
        k, v = kv.split("=", 1)
        overrides[k] = json.loads(v)
    rows: list[dict] = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rows += run_seed(seed, args.episodes, args.hz, not args.deterministic, **overrides)
    per, overall = summarise(rows, args.episodes)
    print()
    print(realtime_text({"args": vars(args), "per_episode": per, "overall": overall}))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "machine": machine("cpu"),
                    "args": vars(args),
                    "per_episode": per,
                    "overall": overall,
                    "rows": rows,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
