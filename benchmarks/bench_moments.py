"""Batched uncertain-input predictions (eq. 8) against a point-by-point loop and against GPyTorch.

The workload is one Bellman sweep of the pendulum's value GP: 110 support states in 2-D
(angle, angular velocity) times 41 actions gives 4,510 successor states, each a Gaussian with
its own diagonal variance, all pushed through ``GaussianProcess.expected_mean`` against the 110
support points. It is timed

* as one batched call,
* point by point in a Python loop (one call per query: the straightforward way),
* the same for ``predict`` (deterministic inputs, mean and variance),
* against GPyTorch's own posterior mean, ``gp.model(x).mean`` in eval mode, batched and per point,

for 1 and 2 outputs and for the plain SE kernel and the periodic-images kernel (angle periodic,
5 images), in float64 under ``torch.no_grad()``. One extra row shows the cost of calling with
grad mode on while the hyperparameters require grad (then every call refactorises, by design).

Usage::

    python benchmarks/bench_moments.py [--device cuda] [--json out.json] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import Timing, fmt_ms, header, machine, measure, table, write_json
from torchgpvi.gp import GaussianProcess

N_SUPPORT = 110
N_ACTIONS = 41


@dataclass(frozen=True)
class Config:
    """Benchmark settings (see ``--help``)."""

    device: str
    reps: int
    gpytorch_reps: int
    loop_reps: int
    loop_points: int
    threads: int
    seed: int


@dataclass(frozen=True)
class Row:
    """One measured operation: batched call vs loop of single-point calls."""

    op: str
    outputs: int
    kernel: str
    batched: Timing
    loop: Timing | None
    loop_points: int  # points the loop actually ran over (its times are scaled to all queries)
    ratio: float | None  # loop / batched
    max_abs_diff: float | None  # batched vs loop (or vs our predict, for GPyTorch rows)


def parse_args(argv: list[str] | None = None) -> tuple[Config, str | None]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--json", default=None, help="write the figures to this path")
    p.add_argument("--reps", type=int, default=50, help="repetitions of our batched calls")
    p.add_argument("--gpytorch-reps", type=int, default=5, help="repetitions of GPyTorch batched")
    p.add_argument("--loop-reps", type=int, default=3, help="repetitions of each loop")
    p.add_argument(
        "--loop-points",
        type=int,
        default=N_SUPPORT * N_ACTIONS,
        help="points each loop runs over; times are scaled to all 4,510 (default: all)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="few repetitions (a smoke test)")
    a = p.parse_args(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: no CUDA device is available")
    if a.quick:
        a.reps, a.gpytorch_reps, a.loop_reps, a.loop_points = 5, 1, 1, 451
    cfg = Config(
        a.device,
        a.reps,
        a.gpytorch_reps,
        a.loop_reps,
        min(a.loop_points, N_SUPPORT * N_ACTIONS),
        a.threads,
        a.seed,
    )
    return cfg, a.json


def workload(cfg: Config, outputs: int, periodic: bool):
    """The value GP on 110 pendulum states and the 4,510 successor-state Gaussians."""
    g = torch.Generator().manual_seed(cfg.seed)
    kw = {"dtype": torch.float64}
    lo = torch.tensor([-math.pi, -8.0], **kw)
    span = torch.tensor([2 * math.pi, 16.0], **kw)
    X = torch.rand(N_SUPPORT, 2, generator=g, **kw) * span + lo
    Y = torch.stack([torch.cos(X[:, 0]) - 0.01 * X[:, 1] ** 2, torch.sin(X[:, 0]) * X[:, 1]], -1)
    Y = Y[:, :outputs]  # n x k
    gp = GaussianProcess(X, Y, periodic=(0,) if periodic else (), device=cfg.device)
    ls = torch.tensor([[1.0, 3.0], [0.8, 2.5]], **kw)[:outputs]
    gp.set_hyperparameters(lengthscale=ls, outputscale=1.0, noise=1e-3)
    # successor states: one Euler step of (theta, omega) under each of 41 torques
    a = torch.linspace(-1.0, 1.0, N_ACTIONS, **kw)
    theta = X[:, :1] + 0.1 * X[:, 1:]
    omega = X[:, 1:] + 0.5 * a
    mu = torch.stack([theta.expand(-1, N_ACTIONS), omega], -1).reshape(-1, 2)
    mu[:, 0] = torch.remainder(mu[:, 0] + math.pi, 2 * math.pi) - math.pi
    var = torch.rand(mu.shape, generator=g, **kw) * 1e-2 + 1e-4
    return gp, mu.to(cfg.device), var.to(cfg.device)


def loop_timing(cfg: Config, fn_one, n_all: int) -> tuple[Timing, torch.Tensor]:
    """Time ``fn_one(i)`` for ``i < loop_points``, scaled to ``n_all`` points."""
    P = cfg.loop_points
    for i in range(min(P, 20)):
        fn_one(i)
    out: list[torch.Tensor] = []

    def run() -> None:
        out.clear()
        out.extend(fn_one(i) for i in range(P))

    t = measure(run, cfg.loop_reps, warmup=0, device=cfg.device)
    scale = n_all / P
    return Timing(t.median * scale, t.p90 * scale, t.reps), torch.stack(out)


def bench_case(cfg: Config, outputs: int, periodic: bool) -> list[Row]:
    gp, mu, var = workload(cfg, outputs, periodic)
    kernel = "periodic" if periodic else "SE"
    q = mu.shape[0]
    P = cfg.loop_points
    rows = []
    with torch.no_grad():
        # ---- expected_mean (eq. 8)
        em = gp.expected_mean(mu, var)
        t_b = measure(lambda: gp.expected_mean(mu, var), cfg.reps, device=cfg.device)
        t_l, em_l = loop_timing(cfg, lambda i: gp.expected_mean(mu[i], var[i]), q)
        diff = float((em[:P] - em_l).abs().max())
        ratio = t_l.median / t_b.median
        rows.append(Row("expected_mean", outputs, kernel, t_b, t_l, P, ratio, diff))
        # ---- predict (eq. 5-6, mean and variance)
        pm, pv = gp.predict(mu)
        t_b = measure(lambda: gp.predict(mu), cfg.reps, device=cfg.device)
        t_l, pl = loop_timing(cfg, lambda i: torch.stack(gp.predict(mu[i])), q)
        diff = max(float((pm[:P] - pl[:, 0]).abs().max()), float((pv[:P] - pl[:, 1]).abs().max()))
        rows.append(Row("predict", outputs, kernel, t_b, t_l, P, t_l.median / t_b.median, diff))
        # ---- GPyTorch's posterior mean, eval mode (its cached prediction strategy)
        model = gp.model
        xb = mu.unsqueeze(0).expand(outputs, -1, -1)
        gm = model(xb).mean.transpose(0, 1)
        t_b = measure(lambda: model(xb).mean, cfg.gpytorch_reps, warmup=1, device=cfg.device)
        t_l, gl = loop_timing(
            cfg, lambda i: model(mu[i : i + 1].unsqueeze(0).expand(outputs, 1, 2)).mean[:, 0], q
        )
        diff = float(torch.maximum((gm - pm).abs().max(), (gl - pm[:P]).abs().max()))
        rows.append(
            Row(
                "gpytorch model(x).mean",
                outputs,
                kernel,
                t_b,
                t_l,
                P,
                t_l.median / t_b.median,
                diff,
            )
        )
    # ---- grad mode on, hyperparameters requiring grad: refactorises on every call
    with torch.enable_grad():
        t_g = measure(lambda: gp.expected_mean(mu, var), max(3, cfg.reps // 5), device=cfg.device)
    rows.append(Row("expected_mean, grad mode", outputs, kernel, t_g, None, 0, None, None))
    return rows


def render(rows: list[Row], n_query: int) -> str:
    body = []
    for r in rows:
        loop = "-" if r.loop is None else r.loop.ms()
        if r.loop is not None and r.loop_points < n_query:
            loop += f" (x{n_query / r.loop_points:.0f})"
        body.append(
            [
                r.op,
                r.outputs,
                r.kernel,
                r.batched.ms(),
                loop,
                "-" if r.ratio is None else f"{r.ratio:.0f}x",
                "-" if r.max_abs_diff is None else f"{r.max_abs_diff:.1e}",
            ]
        )
    return table(
        [
            "operation",
            "k",
            "kernel",
            "batched ms (med / p90)",
            "loop ms (med / p90)",
            "loop/batched",
            "max |diff|",
        ],
        body,
    )


def render_vs_gpytorch(rows: list[Row]) -> str:
    """Our predict (mean *and* variance) vs GPyTorch's mean only."""
    ours = {(r.outputs, r.kernel): r for r in rows if r.op == "predict"}
    body = []
    for r in rows:
        if r.op != "gpytorch model(x).mean":
            continue
        o = ours[(r.outputs, r.kernel)]
        body.append(
            [
                r.outputs,
                r.kernel,
                fmt_ms(r.batched.median),
                fmt_ms(o.batched.median),
                f"{r.batched.median / o.batched.median:.0f}x",
                fmt_ms(r.loop.median / N_SUPPORT / N_ACTIONS),
                fmt_ms(o.loop.median / N_SUPPORT / N_ACTIONS),
            ]
        )
    return table(
        [
            "k",
            "kernel",
            "GPyTorch batched ms",
            "predict batched ms",
            "speed-up",
            "GPyTorch ms/point",
            "predict ms/point",
        ],
        body,
    )


def main(argv: list[str] | None = None) -> None:
    cfg, json_path = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    info = machine(cfg.device)
    rows: list[Row] = []
    for periodic in (False, True):
        for outputs in (1, 2):
            rows.extend(bench_case(cfg, outputs, periodic))
    n_query = N_SUPPORT * N_ACTIONS
    print(
        header(
            f"expected_mean / predict: {n_query} queries ({N_SUPPORT} states x "
            f"{N_ACTIONS} actions) vs {N_SUPPORT} support points, d=2, float64, no_grad",
            info,
        )
    )
    print()
    print(render(rows, n_query))
    print()
    print("predict (mean + variance) vs GPyTorch posterior mean (medians)")
    print(render_vs_gpytorch(rows))
    if json_path:
        write_json(
            json_path,
            {
                "benchmark": "bench_moments",
                "machine": info,
                "config": cfg,
                "n_query": n_query,
                "n_support": N_SUPPORT,
                "rows": rows,
            },
        )


if __name__ == "__main__":
    main()
