"""The benchmark suite's entry point: backup sweeps and control steps, with a loop reference.

Measured in one run, on one device (``--device``; one CPU thread by default):

* one full backup sweep (``OnlineValueIteration.sweep``: dynamics moments at every
  (support state, action) pair, closed-form expected reward, moment-matched expected value,
  max over actions, new GP^v targets) at the paper's sizes (110 value points x 41 actions x
  140 dynamics points, pendulum: 2-D state, 1-D action, periodic angle), at the blimp's size
  of the paper's 0.25 s figure (100 x 41 x 69), and at 300 x 300 and 1,000 x 1,000 points;
* one control step (``act`` + ``observe``, which includes the sweep) at the paper's sizes, on
  the pendulum with epsilon-greedy actions, support sets capped at their size (so a step that
  adds a point evicts the oldest), hyperparameter training off (it runs in the background in
  the real loop);
* the straightforward reference: the same Q-values computed one (state, action) pair at a time
  in a Python loop, with GPyTorch's own posterior for the dynamics (``model(x)``) and eq. 8
  written out for the expected value; its time is measured on ``--loop-pairs`` pairs and
  scaled to all of them, and its Q-values are compared with the batched ones.

Each sweep is timed as the agent runs it during learning: after a step that changed only
GP^d's targets (an eq. 9 projection), so the dynamics' query-side cache is valid; the cost of a
sweep right after GP^d's factor changed (new hyperparameters, an eviction) is the "cold" column,
and a sweep on models no transition changed since the last one (the sweeps a learner runs
between transitions, which reuse the backup's linear map ``I_R + gamma W alpha`` while it fits
in ``QFunction.cache_limit``) is the "repeated" column. The "cutoff" columns time the sweep
with a per-term cutoff of 1e-10 on top of the truncation (``value_cutoff``, off by default)
and give its largest relative Q error against the full sum.

Usage::

    python benchmarks/run.py [--json PATH] [--device cuda] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import fmt_ms, header, machine, table, write_json
from torchgpvi.envs import PaperPendulum
from torchgpvi.rollout import rollout
from torchgpvi.testing import scenario_agent

PAPER_UPDATE_S = 0.25  # the paper's time of one update of all 100 value points (2009 laptop)


@dataclass(frozen=True)
class Stats:
    """Median, 99th percentile and count of repeated times, in seconds."""

    median: float
    p99: float
    reps: int

    @staticmethod
    def of(times: list[float]) -> Stats:
        s = np.sort(np.asarray(times))
        return Stats(
            float(np.median(s)), float(s[min(len(s) - 1, math.ceil(0.99 * len(s)) - 1)]), len(s)
        )


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_sweeps(agent, reps: int, *, cold: bool = False, repeated: bool = False) -> Stats:
    """Time ``agent.sweep()``. Before each (untimed) GP^d projects (new targets, same factor:
    what most steps do); ``cold``: GP^d's factor is rebuilt instead (as after new
    hyperparameters or an eviction); ``repeated``: nothing changes (the sweeps a learner
    runs between two transitions, which reuse the backup's linear map where it fits)."""
    dev = agent.device
    gp = agent.dynamics.gp
    for _ in range(2):
        agent.sweep(repeated=repeated)
    times = []
    for _ in range(reps):
        if cold:
            gp.refresh()  # a new factor, as after new hyperparameters or an eviction
        elif not repeated:  # what a projection does: new targets, same factor
            gp.set_targets(gp.targets * (1.0 + 1e-9))
        _sync(dev)
        t0 = time.perf_counter()
        agent.sweep(repeated=repeated)
        _sync(dev)
        times.append(time.perf_counter() - t0)
    return Stats.of(times)


def truncation_error(agent) -> tuple[int, float]:
    """The periodic images per side the sweep keeps (``value_truncation``) and the largest
    relative difference of its Q-values from the full eq. 8 sum."""
    qf = agent.q_function
    S, A = agent.value.inputs, agent.action_grid
    with torch.no_grad():
        cut = qf.backup(S, A).q
        var = qf.next_state.support_grid(agent.value, A)[1]
        images = qf.value_images(S, A, var)
        tol, qf.truncation = qf.truncation, 0.0
        full = qf.backup(S, A).q
        qf.truncation = tol
        err = ((cut - full).abs() / full.abs().clamp_min(1e-300)).max()
    n = agent.value.gp.n_images
    return (n if images is None else images), float(err)


CUTOFF = 1e-10
"""The per-term cutoff the "cutoff ms" column times (``value_cutoff``; off by default)."""


def cutoff_error(agent, cutoff: float = CUTOFF) -> float:
    """The largest relative difference of the sweep's Q-values with ``cutoff`` (and the
    agent's own truncation) from the full eq. 8 sum."""
    qf = agent.q_function
    S, A = agent.value.inputs, agent.action_grid
    old = qf.cutoff, qf.truncation
    with torch.no_grad():
        qf.cutoff = cutoff
        cut = qf.backup(S, A).q
        qf.cutoff, qf.truncation = 0.0, 0.0
        full = qf.backup(S, A).q
        qf.cutoff, qf.truncation = old
    return float(((cut - full).abs() / full.abs().clamp_min(1e-300)).max())


def learned_agent(episodes: int, seed: int, device: torch.device):
    """The deterministic pendulum preset after ``episodes`` episodes of learning (seed
    ``seed``): the main job's support sets and learned hyperparameters."""
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    agent = pendulum_agent(seed, background=False, device=device)
    train(PaperPendulum(), agent, episodes, seed=seed)
    return agent


def time_steps(agent, steps: int, seed: int) -> dict[str, Stats | float]:
    """Time ``act`` + ``observe`` on the pendulum, split by what the step did.

    Returns:
        ``all``, ``projected`` (no point added: the eq. 9 projection), ``added`` (a point added
        to either support set, evicting the oldest) as :class:`Stats`, and the fractions of steps
        that added a GP^d and a GP^v point.
    """
    env = PaperPendulum()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    dev = agent.device

    def clock() -> float:
        _sync(dev)
        return time.perf_counter()

    times, added_d, added_v = [], [], []
    done = 0
    while done < steps + 5:  # episodes of the paper's length, from random states
        start = [rng.uniform(-math.pi, math.pi), rng.uniform(-3.0, 3.0)]
        run = rollout(
            env,
            agent.act,
            learner=agent,
            max_steps=min(50, steps + 5 - done),
            options={"state": start},
            timer=clock,
        )
        for ms, info in zip(run.step_ms.tolist(), run.learned):
            if done >= 5:  # warm-up
                times.append(1e-3 * ms)
                added_d.append(info.added_dynamics)
                added_v.append(info.added_value)
            done += 1
    any_added = [d or v for d, v in zip(added_d, added_v)]
    proj = [t for t, a in zip(times, any_added) if not a]
    add = [t for t, a in zip(times, any_added) if a]
    return {
        "all": Stats.of(times),
        "projected": Stats.of(proj) if proj else Stats(math.nan, math.nan, 0),
        "added": Stats.of(add) if add else Stats(math.nan, math.nan, 0),
        "added_dynamics": float(np.mean(added_d)),
        "added_value": float(np.mean(added_v)),
    }


def loop_reference(agent, pairs: int, seed: int) -> tuple[float, float]:
    """Per-pair Q-values with GPyTorch's posterior and eq. 8 written out, in a Python loop.

    Returns:
        ``(seconds per full sweep (scaled), max |Q_loop - Q_batched|)`` over ``pairs`` pairs.
    """
    from torchgpvi.utils import wrap_periodic

    S = agent.value.inputs
    A = agent.action_grid
    m, p = S.shape[0], A.shape[0]
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(m * p, generator=g)[:pairs]
    dyn = agent.dynamics.gp
    model, lik = dyn.model, dyn.likelihood
    model.eval()
    lik.eval()
    val = agent.value.gp
    vf = val.factor()
    Xv, beta = val.inputs, vf.alpha[0]  # n x d, n
    ell2, sf2 = vf.lengthscale[0].square(), vf.outputscale[0]
    per = agent.config.periodic
    if len(per) > 1:  # pragma: no cover - the pendulum has one angle
        raise NotImplementedError("the loop reference handles one periodic coordinate")
    P = 2 * math.pi
    gamma = agent.config.gamma

    def q_one(i: int) -> torch.Tensor:
        s, a = S[i // p], A[i % p]
        x = torch.cat([s, a]).view(1, -1)
        xb = x.unsqueeze(0).expand(dyn.num_outputs, *x.shape)  # one batch per output
        post = lik(model(xb))  # GPyTorch's own predictive distribution
        mean, var = post.mean[:, 0], post.variance[:, 0]  # d each
        mu = wrap_periodic(s + mean, per)
        ir = agent.reward.expected(mu.view(1, -1), var.view(1, -1))[0]
        # eq. 8: E[k(x, x_j)] = sf2 |Lambda^-1 Sigma + I|^-1/2 exp(-1/2 d^T (Lambda + Sigma)^-1 d)
        tot = ell2 + var
        c = sf2 * torch.sqrt(torch.prod(ell2 / tot))
        diff = mu.view(1, -1) - Xv
        ek = torch.zeros(Xv.shape[0], dtype=S.dtype, device=S.device)
        shifts = [0.0] if not per else [-P, 0.0, P]
        for j in per:  # wrapped difference, three images (the kernel's definition)
            diff[:, j] = diff[:, j] - P * torch.round(diff[:, j] / P)
        for sh in shifts:
            dd = diff.clone()
            for j in per:
                dd[:, j] = dd[:, j] + sh
            ek = ek + c * torch.exp(-0.5 * (dd.square() / tot).sum(-1))
        ev = (ek * beta).sum()
        return ir + gamma * ev

    with torch.no_grad():
        for i in idx[:5].tolist():  # warm-up
            q_one(i)
        _sync(agent.device)
        t0 = time.perf_counter()
        q_loop = torch.stack([q_one(i) for i in idx.tolist()])
        _sync(agent.device)
        elapsed = time.perf_counter() - t0
        res = agent.q_function.backup(S, A)
        q_batched = res.q.reshape(-1)[idx]
    return elapsed * (m * p) / pairs, float((q_loop - q_batched).abs().max())


def main(argv: list[str] | None = None) -> dict[str, object]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="also write the figures to this path")
    ap.add_argument(
        "--device", default="cpu", help="cpu (default), cuda (the CPU if none), or auto"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (CPU)")
    ap.add_argument("--reps", type=int, default=200, help="sweeps timed at the paper's sizes")
    ap.add_argument("--steps", type=int, default=500, help="control steps timed")
    ap.add_argument("--loop-pairs", type=int, default=300, help="pairs the loop reference runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="few repetitions, no 1,000 x 1,000")
    ap.add_argument(
        "--learned-episodes",
        type=int,
        default=10,
        help="also time the sweep of the deterministic preset agent after this many episodes "
        "of learning (the main job's sizes and learned hyperparameters; 0: skip)",
    )
    a = ap.parse_args(argv)
    if a.device == "auto":
        a.device = "cuda" if torch.cuda.is_available() else "cpu"
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        print("--device cuda: no CUDA device is available; running on the CPU")
        a.device = "cpu"
    if a.quick:
        a.reps, a.steps, a.loop_pairs = 10, 30, 40
        a.learned_episodes = min(a.learned_episodes, 1)
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    info = machine(dev)
    print(header("benchmarks/run.py: backup sweeps and control steps", info))

    rows: list[list[object]] = []
    figures: dict[str, object] = {}

    def sweep_row(name: str, nv: int, nd: int, reps: int, key: str | None, agent=None) -> Stats:
        if agent is None:
            agent, _ = scenario_agent(nv, nd, 41, seed=a.seed, device=dev)
        warm = time_sweeps(agent, reps)
        cold = time_sweeps(agent, max(3, reps // 10), cold=True)
        again = time_sweeps(agent, reps, repeated=True)
        images, err = truncation_error(agent)
        qf, tol = agent.q_function, agent.q_function.truncation
        qf.truncation = 0.0
        full = time_sweeps(agent, reps)
        qf.truncation = tol
        own_cut, qf.cutoff = qf.cutoff, CUTOFF
        cut = time_sweeps(agent, reps)
        qf.cutoff = own_cut
        cut_err = cutoff_error(agent)
        p = agent.action_grid.shape[0]
        rows.append(
            [
                name,
                f"{len(agent.value)} x {p} x {len(agent.dynamics)}",
                fmt_ms(warm.median),
                fmt_ms(warm.p99),
                fmt_ms(cold.median),
                fmt_ms(again.median),
                fmt_ms(full.median),
                f"{2 * images + 2} of {2 * agent.value.gp.n_images + 2}",
                f"{err:.1e}",
                fmt_ms(cut.median),
                f"{cut_err:.1e}",
                warm.reps,
            ]
        )
        if key:
            figures[key] = 1e3 * warm.median
            figures[key + "_p99"] = 1e3 * warm.p99
            figures[key + "_cold"] = 1e3 * cold.median
            figures[key + "_repeated"] = 1e3 * again.median
            figures[key + "_full_sum"] = 1e3 * full.median
            figures[key + "_images"] = 2 * images + 2
            figures[key + "_truncation_rel_error"] = err
            figures[key + "_cutoff"] = 1e3 * cut.median
            figures[key + "_cutoff_rel_error"] = cut_err
        return warm

    paper = sweep_row("sweep, paper's pendulum sizes", 110, 140, a.reps, "sweep_ms_paper")
    blimp = sweep_row("sweep, paper's 0.25 s case", 100, 69, a.reps, "sweep_ms_100x69")
    sweep_row("sweep", 300, 300, max(5, a.reps // 10), "sweep_ms_300")
    if not a.quick:
        sweep_row("sweep", 1000, 1000, 3, "sweep_ms_1000")
    if a.learned_episodes:
        learned = learned_agent(a.learned_episodes, a.seed, dev)
        sweep_row(
            f"sweep, main job after {a.learned_episodes} episodes",
            0,
            0,
            a.reps,
            "sweep_ms_main_job",
            agent=learned,
        )

    agent, _ = scenario_agent(110, 140, 41, seed=a.seed, device=dev)
    st = time_steps(agent, a.steps, a.seed)
    step = st["all"]
    figures["step_ms"] = 1e3 * step.median
    figures["step_ms_p99"] = 1e3 * step.p99
    for kind in ("projected", "added"):
        figures[f"step_ms_{kind}"] = 1e3 * st[kind].median
        figures[f"step_ms_{kind}_p99"] = 1e3 * st[kind].p99
    frac = {k: st[k] for k in ("added_dynamics", "added_value")}
    figures.update({f"step_fraction_{k}": v for k, v in frac.items()})

    loop_s, diff = loop_reference(agent, a.loop_pairs, a.seed)
    figures["loop_sweep_ms"] = 1e3 * loop_s
    figures["speedup_vs_loop"] = loop_s / paper.median
    figures["loop_max_abs_diff"] = diff
    figures["paper_update_ratio"] = PAPER_UPDATE_S / blimp.median

    print()
    print(
        table(
            [
                "what",
                "size (value x actions x dynamics)",
                "median ms",
                "p99 ms",
                "cold ms",
                "repeated ms",
                "full sum ms",
                "images",
                "trunc. rel err",
                "cutoff ms",
                "cutoff rel err",
                "reps",
            ],
            rows,
        )
    )
    print()
    print(
        table(
            ["what", "median ms", "p99 ms", "note"],
            [
                [
                    "step (act + observe, incl. sweep)",
                    fmt_ms(step.median),
                    fmt_ms(step.p99),
                    f"{step.reps} steps; {100 * frac['added_dynamics']:.0f} % added a GP^d point, "
                    f"{100 * frac['added_value']:.0f} % a GP^v point",
                ],
                [
                    "  steps that only projected (eq. 9)",
                    fmt_ms(st["projected"].median),
                    fmt_ms(st["projected"].p99),
                    f"{st['projected'].reps} steps",
                ],
                [
                    "  steps that added (and evicted) a point",
                    fmt_ms(st["added"].median),
                    fmt_ms(st["added"].p99),
                    f"{st['added'].reps} steps",
                ],
                [
                    "loop reference, one sweep",
                    fmt_ms(loop_s),
                    "-",
                    f"GPyTorch per pair; {a.loop_pairs} pairs timed, scaled to 4510",
                ],
            ],
        )
    )
    print()
    print(
        f"speed-up of the batched sweep over the loop: {figures['speedup_vs_loop']:.0f}x "
        f"(max |Q difference| {diff:.1e})"
    )
    print(
        f"paper's 0.25 s for one 100-point update / ours at 100 x 41 x 69: "
        f"{figures['paper_update_ratio']:.0f}x"
    )
    if a.json:
        write_json(a.json, {"machine": info, "settings": vars(a), "figures": figures})
        print(f"wrote {a.json}")
    return figures


if __name__ == "__main__":
    main()
