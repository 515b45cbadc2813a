"""``torchgpvi bench``: the pendulum agent's step time on this machine, with installed code only.

It learns online on the paper's pendulum for ``--warm-steps`` steps (the support sets grow to
their working sizes), then times ``--steps`` further control steps (``act`` + ``observe``, one
backup sweep each, in this thread: ``background=False``; hyperparameter rounds excluded, as in
``benchmarks/run.py``) and one greedy ``act``; median and 90th percentile in ms, printed and
written to ``<run folder>/results.json``.
The full benchmark suite (sweeps at the paper's sizes, the loop reference, GP kernels) is
``make bench`` in a source checkout (``benchmarks/``, not installed; ``benchmarks/run.py`` is its
entry point).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from torchgpvi.cli.common import (
    Progress,
    RunArgs,
    RunFolder,
    check_device,
    check_min,
    check_writable_dir,
    run_command,
    write_json,
)

__all__ = ["Bench", "main", "run"]

ENV = "PaperPendulum-v0"


@dataclass(frozen=True)
class Bench(RunArgs):
    """Time the pendulum agent's control step (act + observe) on this machine."""

    warm_steps: int = 150
    """online steps before timing, 3 episodes of 50 (>= 1)"""
    steps: int = 50
    """timed control steps (>= 1)"""
    threads: int = 1
    """torch CPU threads (>= 1)"""


def check(args: Bench) -> None:
    """Every check that can fail, before any work."""
    check_min(args.seed, "--seed", 0, "a seed")
    check_min(args.warm_steps, "--warm-steps", 1, "online steps before timing")
    check_min(args.steps, "--steps", 1, "timed steps")
    check_min(args.threads, "--threads", 1, "torch threads")
    check_device(args.device)
    check_writable_dir(args.logdir, "--logdir")


def _times_ms(fn: Callable[[], object], reps: int, device: str) -> tuple[float, float]:
    """Median and nearest-rank 90th percentile (ms) of ``reps`` calls of ``fn``, with CUDA
    synchronised after each call on a CUDA ``device``."""
    import numpy as np
    import torch

    cuda = torch.device(device).type == "cuda"
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        if cuda:
            torch.cuda.synchronize(device)
        times.append(1e3 * (time.perf_counter() - t0))
    s = np.sort(times)
    return float(np.median(s)), float(s[min(len(s) - 1, int(np.ceil(0.9 * len(s))) - 1)])


def run(args: Bench) -> int:
    """The command's body (after parsing)."""
    check(args)
    import numpy as np
    import torch

    from torchgpvi.envs import PaperPendulum
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.provenance import machine

    torch.set_num_threads(args.threads)
    folder = RunFolder(args.logdir, args.name or "bench", ENV, args.seed)
    with folder.starting():
        # the work of one step in this thread (background=False): the backup sweep is timed
        agent = pendulum_agent(args.seed, device=args.device, train_every=10**9, background=False)
    env = PaperPendulum()
    progress = Progress(args.warm_steps + args.steps, "step", args.progress)
    obs, _ = env.reset(seed=args.seed)
    state = {"s": np.asarray(obs, dtype=np.float64)}

    def step() -> None:
        s = state["s"]
        a = agent.act(s)
        s1, _, _, truncated, _ = env.step(a)
        agent.observe(s, a, s1)
        state["s"] = env.reset()[0] if truncated else s1
        progress.update(1)

    try:
        for _ in range(args.warm_steps):
            step()
        step_ms = _times_ms(step, args.steps, args.device)
    finally:
        progress.close()
    greedy = lambda: agent.act(state["s"], explore=False)  # noqa: E731
    greedy(), greedy()  # warm-up
    act_ms = _times_ms(greedy, 20, args.device)
    print(f"{'pendulum agent step':<20s}  median ms  p90 ms")
    for label, (med, p90) in (("act + observe", step_ms), ("greedy act", act_ms)):
        print(f"{label:<20s}  {med:9.2f}  {p90:6.2f}")
    print(f"support sets: |D^d| {len(agent.dynamics)}, |D^v| {len(agent.value)}")
    write_json(
        folder / "results.json",
        {
            "args": dataclasses.asdict(args),
            "machine": machine(args.device),
            "step_ms": step_ms[0],
            "step_ms_p90": step_ms[1],
            "act_ms": act_ms[0],
            "act_ms_p90": act_ms[1],
            "n_dynamics": len(agent.dynamics),
            "n_value": len(agent.value),
        },
    )
    print(f"run folder: {folder.path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi bench [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi bench", Bench, run, argv)
