#!/usr/bin/env python
"""The control path at one torch thread and at torch's default thread count, per learner.

    python benchmarks/threads.py --json docs/data/threads.json     # about 2 minutes, alone

One ``from_env`` agent on Pendulum-v1 (``CosSinToAngle``), filled by ``learn`` (``--fill``
steps, in process), then timed as a user's process runs it: ``torch.set_num_threads`` at 1 and
at the default (what torch chose at start-up, the machine's cores). Per setting and learner:

* ``act`` and ``predict`` (one observation), median / p99 / max over ``--calls`` calls, from
  states along the greedy trajectory;
* ``learn``: ms per environment step over ``--learn-steps`` steps (with the process learner,
  the steps plus the wait for it to catch up).

Rows: the in-process learner (the default) and a learner process (``background=True``), each at
``AgentConfig.threads=1`` (the default: every call of the agent at one thread) and at
``threads=None`` (the caller's setting; beside a learner process ``act`` / ``predict`` still
run at one thread), and ``process, threads=None, unpinned``: that last handling switched off too,
the control path at the caller's thread count beside a busy learner process (what issue 25
measured: 97 ms ``predict``). Needs the CPU to itself.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import header, machine, write_json
from scripts.docs_blocks.timing import threads_table

LEARNERS = {  # name -> (a learner process, AgentConfig.threads, the process's act pinned)
    "in-process": (False, 1, True),
    "in-process, threads=None": (False, None, True),
    "process": (True, 1, True),
    "process, threads=None": (True, None, True),
    "process, threads=None, unpinned": (True, None, False),
}


def _env():
    import gymnasium as gym

    from torchgpvi.wrappers import CosSinToAngle

    return CosSinToAngle(gym.make("Pendulum-v1"))


def _stats(seconds: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(seconds)
    return {
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


def _states(agent, n: int) -> np.ndarray:
    env = _env()
    obs, _ = env.reset(seed=123)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(agent.predict(obs)[0])
        if term or trunc:
            obs, _ = env.reset()
    return np.asarray(out)


def measure(agent, threads: int, calls: int, learn_steps: int) -> dict[str, dict[str, float]]:
    torch.set_num_threads(threads)
    states = _states(agent, calls)
    out = {}
    for name, fn in (("act", agent.act), ("predict", lambda s: agent.predict(s))):
        for s in states[:10]:  # warm
            fn(s)
        times = []
        for s in states:
            t0 = time.perf_counter()
            fn(s)
            times.append(time.perf_counter() - t0)
        out[name] = _stats(times)
    t0 = time.perf_counter()
    agent.learn(learn_steps, reset_num_timesteps=False)
    out["learn"] = {"ms_per_step": 1e3 * (time.perf_counter() - t0) / learn_steps}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fill", type=int, default=400, help="learn steps before timing")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--learn-steps", type=int, default=60)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from torchgpvi import OnlineValueIteration, QuadraticReward
    from torchgpvi.learning.base import unchanged_threads
    from torchgpvi.learning.process import ProcessLearner

    default = torch.get_num_threads()
    info = machine("cpu")
    info["torch_threads"] = default
    print(header("benchmarks/threads.py: the control path at 1 and at default threads", info))
    torch.set_num_threads(1)
    base = OnlineValueIteration.from_env(_env(), QuadraticReward([1, 0.1], periodic=[0]), seed=0)
    base.learn(a.fill)
    results: dict[str, dict] = {}
    for learner, (process, agent_threads, pinned) in LEARNERS.items():
        for threads in (1, default):
            agent = base  # one agent throughout; a learner process is started on it
            agent.config = agent.config.replace(threads=agent_threads)
            if process:
                agent.start_learning()
            patch = contextlib.nullcontext()
            if not pinned:
                patch = _unpinned(ProcessLearner, unchanged_threads)
            with patch:
                r = measure(agent, threads, a.calls, a.learn_steps)
            if process:
                agent.stop_learning()
            torch.set_num_threads(1)
            key = f"{learner} @ {threads} thread{'s' if threads > 1 else ''}"
            results[key] = r
    base.close()
    print(threads_table(results))
    out = {"machine": info, "settings": vars(a), "results": results}
    if a.json:
        write_json(a.json, out)
    return out


@contextlib.contextmanager
def _unpinned(cls, replacement):
    saved = cls.control_threads
    cls.control_threads = lambda self: replacement()
    try:
        yield
    finally:
        cls.control_threads = saved


if __name__ == "__main__":
    main()
