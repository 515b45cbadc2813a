#!/usr/bin/env python
"""Every fault of the process learner, timed: what happens and how long it takes.

    python benchmarks/learner_faults.py --json docs/data/learner_faults.json   # about 1 minute

The pendulum preset with the process learner (``background=True``, small sizes so that a case
is quick), per case (``--repeats`` times, the median and the largest):

* ``close`` with publications waiting in the learner's queue (a run of observes nobody adopted):
  seconds until ``close()`` returns and the process is gone;
* a hung learner (SIGSTOP): seconds until ``wait_learning`` raises ``LearnerTimeoutError``;
  whether ``save`` then raises and writes nothing; ``close()`` of the hung process (it escalates
  to SIGKILL);
* the learner killed (SIGKILL), 60 transitions observed while it is dead, ``restart_learning()``:
  how many were kept and learned (the agent's step count against the models');
* the owner killed (SIGTERM, SIGKILL), the agent dropped (garbage-collected) and the interpreter
  exiting with a hung learner and no ``close()``: seconds until the learner process is gone;
* an absurd state (``theta_dot = 1e200``): rejected naming ``next_state``, the models unchanged,
  the learner alive;
* starting a learner, in a fresh interpreter per start method: seconds of the first start and
  of the later ones (``forkserver``, the default where the platform has it, pays the imports of
  torch, GPyTorch and the package once, in the fork server; ``spawn`` pays them per learner).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from benchmarks.common import header, machine, write_json
from scripts.docs_blocks.timing import learner_faults_table

SMALL = {"value_points": 20, "n_actions": 5, "train_every": 5}


def _transitions(seed: int, steps: int):
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.rollout import rollout

    rng = np.random.default_rng(seed)
    env = PaperPendulum(max_steps=steps)
    traj = rollout(env, lambda s: rng.uniform(-5, 5, 1), max_steps=steps, seed=seed)
    return list(zip(traj.states[:-1], traj.actions, traj.states[1:]))


def _gone(pid: int, timeout: float = 30.0) -> float:
    """Seconds until process ``pid`` is gone (or a zombie); ``inf`` past ``timeout``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return time.monotonic() - t0
        except FileNotFoundError:
            return time.monotonic() - t0
        time.sleep(0.005)
    os.kill(pid, signal.SIGKILL)
    return float("inf")


def _agent():
    from torchgpvi.presets import pendulum_agent

    return pendulum_agent(0, background=True, **SMALL)


def case_close() -> dict:
    agent = _agent()
    for s, a, s1 in _transitions(1, 40):
        agent.observe(s, a, s1, adopt=False)  # publications pile up unread
    time.sleep(1.0)
    pid = agent.learner.pid
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        agent.close()
    took = time.monotonic() - t0
    return {"close_s": took, "gone_s": took + _gone(pid)}


def case_hung() -> dict:
    from torchgpvi.errors import LearnerTimeoutError

    agent = _agent()
    for s, a, s1 in _transitions(2, 5):
        agent.observe(s, a, s1)
    agent.wait_learning()
    pid = agent.learner.pid
    os.kill(pid, signal.SIGSTOP)
    for s, a, s1 in _transitions(3, 3):
        agent.observe(s, a, s1)
    t0 = time.monotonic()
    try:
        agent.wait_learning()
        raised = ""
    except LearnerTimeoutError as exc:
        raised = type(exc).__name__
    wait_s = time.monotonic() - t0
    path = os.path.join(tempfile.mkdtemp(), "agent.pt")
    t0 = time.monotonic()
    try:
        agent.save(path)
        save = "written"
    except LearnerTimeoutError as exc:
        save = type(exc).__name__
    save_s = time.monotonic() - t0
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        agent.close()
    close_s = time.monotonic() - t0
    return {
        "wait_raises": raised,
        "wait_s": wait_s,
        "save": save,
        "save_s": save_s,
        "file_written": os.path.exists(path),
        "close_s": close_s,
        "gone_s": close_s + _gone(pid),
    }


def case_dead() -> dict:
    agent = _agent()
    data = _transitions(4, 100)
    for s, a, s1 in data[:40]:
        agent.observe(s, a, s1)
    agent.wait_learning()
    assert len(data) == 100
    os.kill(agent.learner.pid, signal.SIGKILL)
    while agent.learner._proc.proc.is_alive():
        time.sleep(0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s, a, s1 in data[40:]:
            agent.observe(s, a, s1)
        kept = agent.learner.pending
        agent.restart_learning()
        agent.wait_learning()
    out = {
        "observed_while_dead": 60,
        "kept": kept,
        "learned_after_restart": agent.learner_stats.transitions - 40,
        "dropped": agent.learner_stats.dropped,
    }
    agent.close()
    return out


_OWNER = textwrap.dedent(
    """
    import os, signal, sys, time
    from torchgpvi.presets import pendulum_agent
    agent = pendulum_agent(0, background=True, value_points=20, n_actions=5)
    print(agent.learner.pid, flush=True)
    if sys.argv[1] == "hung-exit":
        os.kill(agent.learner.pid, signal.SIGSTOP)
        sys.exit(0)
    time.sleep(120)
    """
)


def case_owner(mode: str) -> dict:
    proc = subprocess.Popen([sys.executable, "-c", _OWNER, mode], stdout=subprocess.PIPE, text=True)
    pid = int(proc.stdout.readline())
    try:
        t0 = time.monotonic()
        if mode in ("SIGTERM", "SIGKILL"):
            proc.send_signal(getattr(signal, mode))
            proc.wait(10)
        elif mode == "hung-exit":
            proc.wait(30)
        gone = time.monotonic() - t0 + _gone(pid)
        return {"learner_gone_s": gone, "owner_rc": proc.poll()}
    finally:
        proc.kill()


_STARTS = textwrap.dedent(
    """
    import json, sys, time
    from torchgpvi.learning import process
    from torchgpvi.presets import pendulum_agent
    if sys.argv[1] == "spawn":
        import multiprocessing as mp
        process._context = lambda: mp.get_context("spawn")
    times = []
    for _ in range(4):
        t0 = time.perf_counter()
        agent = pendulum_agent(0, background=True, value_points=20, n_actions=5)
        times.append(time.perf_counter() - t0)
        agent.close()
    print(json.dumps(times), flush=True)
    """
)


def case_start(method: str) -> dict:
    """Seconds to construct a background agent (its learner started and ready): the first
    start in a fresh interpreter and the median of the three after it."""
    out = subprocess.run(
        [sys.executable, "-c", _STARTS, method], capture_output=True, text=True, check=True
    )
    times = json.loads(out.stdout.splitlines()[-1])
    return {"first_start_s": times[0], "later_start_s": float(np.median(times[1:]))}


def case_gc() -> dict:
    agent = _agent()
    pid = agent.learner.pid
    t0 = time.monotonic()
    del agent
    gc.collect()
    return {"learner_gone_s": time.monotonic() - t0 + _gone(pid)}


def case_absurd() -> dict:
    import torch

    from torchgpvi.errors import InputValidationError

    agent = _agent()
    data = _transitions(7, 6)
    for s, a, s1 in data[:5]:
        agent.observe(s, a, s1)
    agent.wait_learning()
    before = agent.dynamics.inputs.clone()
    s, a, _ = data[5]
    try:
        agent.observe(s, a, np.array([0.1, 1e200]))
        msg = "accepted"
    except InputValidationError as exc:
        msg = str(exc).split(":")[0]
    agent.wait_learning()
    same = bool(torch.equal(agent.dynamics.inputs, before))
    agent.observe(*data[5])
    agent.wait_learning()
    out = {
        "rejected_naming": msg,
        "models_unchanged": same,
        "learner_alive": agent.learner.alive,
        "learned_after": agent.learner_stats.transitions,
    }
    agent.close()
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    info = machine("cpu")
    print(header("benchmarks/learner_faults.py: the process learner's faults", info))
    cases = {
        "close with a full queue": case_close,
        "hung learner (SIGSTOP)": case_hung,
        "owner SIGTERM": lambda: case_owner("SIGTERM"),
        "owner SIGKILL": lambda: case_owner("SIGKILL"),
        "agent garbage-collected": case_gc,
        "interpreter exit, hung learner, no close": lambda: case_owner("hung-exit"),
    }
    results: dict[str, list[dict]] = {}
    for name, fn in cases.items():
        results[name] = [fn() for _ in range(a.repeats)]
        gc.collect()
    results["learner dead for 60 transitions"] = [case_dead()]
    results["absurd state 1e200"] = [case_absurd()]
    for method in ("spawn", "forkserver"):
        results[f"learner start ({method})"] = [case_start(method) for _ in range(a.repeats)]
    print(learner_faults_table(results))
    out = {"machine": info, "repeats": a.repeats, "results": results}
    if a.json:
        write_json(a.json, out)
    return out


if __name__ == "__main__":
    main()
