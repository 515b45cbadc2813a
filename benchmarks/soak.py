"""Soak run: the real-time agent on the pendulum for many steps (default 20,000 at 10 Hz).

The agent runs Algorithm 1 continuously (50-step episodes from ``[-pi, 0]``, epsilon-greedy),
by default as the user runs it: the preset's real-time agent (background learner, support-set
budgets with informative eviction) stepped on the wall clock by
:func:`torchgpvi.realtime.run_realtime` at ``--hz``. ``--hz 0`` runs free (no clock; a
background learner then lags, and catches up at the end: nothing is dropped); ``--sync``
uses the deterministic agent. Per window of steps it reports the median and 99th percentile
step time (free-running: act + env step + observe; on the clock the whole tick, the wait
included, so there the act / observe / adoption p99 are the work), act / observe / adoption p99,
missed deadlines,
the resident memory and the support sizes; at the end, counts of exceptions, non-finite actions
or targets, divergence reports, trainer and learner failures and dropped transitions. A healthy
run has flat step times and flat memory once the sets are full.

Usage::

    python benchmarks/soak.py [--steps 20000] [--hz 10] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import time
import warnings
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import header, machine, rss_mb, write_json
from scripts.docs_blocks.timing import soak_text
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import TorchGPVIWarning
from torchgpvi.presets import pendulum_agent
from torchgpvi.realtime import run_realtime
from torchgpvi.rollout import Step, rollout


def soak(
    steps: int = 20000,
    *,
    window: int = 1000,
    hz: float | None = 10.0,
    capacity_dynamics: int | None = None,
    capacity_value: int | None = None,
    background: bool = True,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, object]:
    """Run the soak and return its figures (see the module docstring).

    Args:
        steps: control steps in all.
        window: steps per reported window.
        hz: the wall-clock rate (``None`` or 0: free-running).
        capacity_dynamics, capacity_value: support budgets (``None``: the preset's).
        background: the real-time agent (else the deterministic one).
        seed: the agent's and the first episode's seed.
        progress: print each window.

    Returns:
        ``{"windows": [...], "summary": {...}}``; each window has ``end_step``,
        ``step_ms_median``, ``step_ms_p99``, ``act_ms_p99``, ``observe_ms_p99``,
        ``adopt_ms_p99``, ``missed``, ``rss_mb``, ``n_dynamics``, ``n_value``.
    """
    torch.manual_seed(seed)
    overrides: dict[str, object] = {"background": background}
    if capacity_dynamics is not None:
        overrides["capacity_dynamics"] = capacity_dynamics
    if capacity_value is not None:
        overrides["capacity_value"] = capacity_value
        overrides["value_points"] = min(200, capacity_value)
    agent = pendulum_agent(seed, **overrides)
    env = PaperPendulum()
    clocked = bool(hz)
    times: list[float] = []
    lat: dict[str, list[float]] = {"act": [], "observe": [], "adopt": [], "late": []}
    windows: list[dict[str, float]] = []
    counts = {"exceptions": 0, "non_finite_actions": 0, "warnings": 0}
    first_exc: str | None = None
    rss0 = rss_mb()
    t_start = time.perf_counter()
    t = 0

    def p99(x: list[float]) -> float:
        return float(np.percentile(x, 99)) if x else math.nan

    def tick() -> None:  # after each step (a failed one included): the window statistics
        if t % window == 0:
            w = np.asarray(times[-window:]) * 1e3
            recent = {k: v[-window:] for k, v in lat.items()}
            windows.append(
                {
                    "end_step": t,
                    "step_ms_median": float(np.median(w)),
                    "step_ms_p99": float(np.percentile(w, 99)),
                    "act_ms_p99": p99(recent["act"]),
                    "observe_ms_p99": p99(recent["observe"]),
                    "adopt_ms_p99": p99(recent["adopt"]),
                    "missed": int((np.asarray(recent["late"]) > 0).sum()),
                    "rss_mb": rss_mb(),
                    "n_dynamics": len(agent.dynamics),
                    "n_value": len(agent.value),
                }
            )
            if progress:
                ww = windows[-1]
                print(
                    f"step {t:6d}: {ww['step_ms_median']:.1f} ms median, "
                    f"{ww['step_ms_p99']:.1f} ms p99 (act {ww['act_ms_p99']:.1f}, observe "
                    f"{ww['observe_ms_p99']:.1f}, adopt {ww['adopt_ms_p99']:.1f}), missed "
                    f"{ww['missed']}, RSS {ww['rss_mb']:.0f} MiB, "
                    f"|D^d| {ww['n_dynamics']}, |D^v| {ww['n_value']}",
                    flush=True,
                )

    def on_step(step: Step) -> None:
        nonlocal t
        times.append(1e-3 * step.ms)
        counts["non_finite_actions"] += int(not np.isfinite(step.action).all())
        if not clocked:  # clocked: counted after the episode, with its latencies
            t += 1
            tick()

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TorchGPVIWarning)
        first = True
        while t < steps:  # 50-step episodes; an exception ends one (counted, the run goes on)
            try:
                kw = {"max_steps": steps - t, "seed": seed if first else None, "on_step": on_step}
                if clocked:
                    ep = run_realtime(env, agent, hz, start_learner=background, **kw)  # type: ignore[arg-type]
                    for i in range(len(ep.act_ms)):  # the episode's steps into the windows
                        t += 1
                        lat["act"].append(float(ep.act_ms[i]))
                        lat["observe"].append(float(ep.observe_ms[i]))
                        lat["adopt"].append(float(ep.adopt_ms[i]))
                        lat["late"].append(float(ep.late_ms[i]))
                        tick()
                else:
                    rollout(env, agent.act, learner=agent, **kw)
            except Exception as exc:
                counts["exceptions"] += 1
                first_exc = first_exc or f"step {t + 1}: {type(exc).__name__}: {exc}"
                t += 1
                tick()
            first = False
        counts["warnings"] = len(caught)
    agent.wait_learning()  # the learner catches up (it may lag a free-running loop)
    targets_finite = bool(torch.isfinite(agent.value.targets).all()) and bool(
        torch.isfinite(agent.dynamics.targets).all()
    )
    full = [w for w in windows if w["end_step"] > 0.1 * steps] or windows
    summary = {
        "steps": steps,
        "hz": float(hz or 0.0),
        "seconds": time.perf_counter() - t_start,
        **counts,
        "first_exception": first_exc,
        "targets_finite": targets_finite,
        "divergences": agent.divergences,
        "trainer_errors": len(agent.trainer_errors),
        "hyperparameter_rounds": agent.dynamics.n_trained + agent.value.n_trained,
        "n_dynamics_final": len(agent.dynamics),
        "n_value_final": len(agent.value),
        "learner_errors": len(agent.learner_errors),
        "transitions_dropped": agent.learner_stats.dropped,
        "missed_deadlines": int((np.asarray(lat["late"]) > 0).sum()),
        "act_ms_p99": p99(lat["act"]),
        "observe_ms_p99": p99(lat["observe"]),
        "adopt_ms_p99": p99(lat["adopt"]),
        "rss_start_mb": rss0,
        "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_growth_after_warmup_mb": full[-1]["rss_mb"] - full[0]["rss_mb"],
        "step_ms_first_window": windows[0]["step_ms_median"] if windows else math.nan,
        "step_ms_last_window": windows[-1]["step_ms_median"] if windows else math.nan,
        "step_ms_ratio_last_to_first_full": full[-1]["step_ms_median"] / full[0]["step_ms_median"],
    }
    agent.close()
    return {"windows": windows, "summary": summary}


def main(argv: list[str] | None = None) -> dict[str, object]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--window", type=int, default=1000)
    ap.add_argument("--hz", type=float, default=10.0, help="wall-clock rate (0: free-running)")
    ap.add_argument("--capacity-dynamics", type=int, default=None, help="default: the preset's")
    ap.add_argument("--capacity-value", type=int, default=None, help="default: the preset's")
    ap.add_argument("--sync", action="store_true", help="the deterministic agent")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    info = machine("cpu")
    print(header("benchmarks/soak.py: a long online run with capped support sets", info))
    out = soak(
        a.steps,
        window=min(a.window, a.steps),
        hz=a.hz or None,
        capacity_dynamics=a.capacity_dynamics,
        capacity_value=a.capacity_value,
        background=not a.sync,
        seed=a.seed,
    )
    print()
    print(soak_text(out))
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), **out})
    return out


if __name__ == "__main__":
    main()
