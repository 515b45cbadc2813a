"""Online support-set updates (``OnlineGP.observe``) against refactorising, and background training.

The model is a pendulum's dynamics GP^d: input ``(theta, omega, torque)`` (``d = 3``), two
outputs, float64, at 100, 300 and 1,000 support points, with the factor cache warm (a
``predict`` before each call). Measured:

* ``observe`` when the point is **added** (block Cholesky append, ``O(n^2)``), when it is
  **projected** (eq. 9: one prediction, the gain, re-solve ``alpha``, ``O(n^2)``), and when the set
  is at ``capacity`` so the **oldest point is evicted** (the factor is dropped and rebuilt at the
  next prediction, ``O(n^3)``); each also with the next one-point ``predict``, which is where
  deferred work lands;
* a full refit, ``gp.gp.refresh()`` (Cholesky from scratch, ``alpha``, images);
* for reference, the ``O(n^2)`` alternative to refactorising on eviction: a rank-1 Cholesky
  update written as a Python loop over columns (what the library chose not to do);
* one background-training round, ``HyperparameterTrainer.step()`` with 50 Adam steps;
* the control loop's throughput (``predict`` of one state x 41 actions) alone, while another
  thread runs a training round's work (``GaussianProcess.fit`` on a private copy), and
  ``predict + observe`` steps alone (the library trains in a learner process, not a thread:
  ``torchgpvi.learning``).

Usage::

    python benchmarks/bench_online.py [--json out.json] [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import (
    Timing,
    fmt_ms,
    header,
    machine,
    measure,
    measure_with_setup,
    summarise,
    table,
    write_json,
)
from torchgpvi.gp import HyperparameterTrainer, OnlineGP

D_IN, D_OUT = 3, 2
NU = 0.05
LO = torch.tensor([-math.pi, -8.0, -1.0], dtype=torch.float64)
SPAN = torch.tensor([2 * math.pi, 16.0, 2.0], dtype=torch.float64)
SCALES = SPAN / 2  # distances measured in units of half the box


@dataclass(frozen=True)
class Config:
    """Benchmark settings (see ``--help``)."""

    sizes: tuple[int, ...]
    reps: int
    train_reps: int
    train_steps: int
    gil_seconds: float
    threads: int
    seed: int


@dataclass(frozen=True)
class UpdateRow:
    n: int
    case: str
    observe: Timing | None
    observe_predict: Timing | None
    refresh: Timing
    speedup: float | None  # refresh / (observe + predict)


@dataclass(frozen=True)
class TrainRow:
    n: int
    steps: int
    round: Timing


@dataclass(frozen=True)
class LoopRow:
    n: int
    loop: str
    background: str
    calls_per_s: float
    median_ms: float
    p99_ms: float
    swaps: int


def parse_args(argv: list[str] | None = None) -> tuple[Config, str | None]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=None, help="write the figures to this path")
    p.add_argument("--sizes", default="100,300,1000", help="support-set sizes, comma-separated")
    p.add_argument("--reps", type=int, default=50, help="repetitions of each update")
    p.add_argument("--train-reps", type=int, default=3, help="training rounds timed per size")
    p.add_argument("--train-steps", type=int, default=50, help="Adam steps per round")
    p.add_argument("--gil-seconds", type=float, default=3.0, help="length of each throughput run")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="few repetitions (a smoke test)")
    a = p.parse_args(argv)
    sizes = tuple(int(s) for s in a.sizes.split(","))
    if a.quick:
        a.reps, a.train_reps, a.train_steps, a.gil_seconds = 5, 1, 5, 0.5
    cfg = Config(sizes, a.reps, a.train_reps, a.train_steps, a.gil_seconds, a.threads, a.seed)
    return cfg, a.json


def dynamics(X: torch.Tensor) -> torch.Tensor:
    """Pendulum increments ``(d theta, d omega)`` for ``(theta, omega, torque)``: ``m x 2``."""
    th, om, u = X.unbind(-1)
    return torch.stack([0.1 * om, 0.1 * (-9.81 * torch.sin(th) + 5.0 * u - 0.1 * om)], -1)


def make_online(n: int, g: torch.Generator, capacity: int | None = None) -> OnlineGP:
    gp = OnlineGP(D_IN, D_OUT, nu=NU, scales=SCALES, capacity=capacity)
    X = torch.rand(n, D_IN, generator=g, dtype=torch.float64) * SPAN + LO
    Y = dynamics(X) + 0.01 * torch.randn(n, D_OUT, generator=g, dtype=torch.float64)
    gp.add(X, Y)
    gp.gp.set_hyperparameters(lengthscale=[1.0, 4.0, 1.0], outputscale=0.1, noise=1e-4)
    gp.gp.refresh()
    return gp


def fresh_point(gp: OnlineGP, g: torch.Generator) -> torch.Tensor:
    """A random input the distance criterion accepts."""
    while True:
        x = torch.rand(D_IN, generator=g, dtype=torch.float64) * SPAN + LO
        if gp.is_new(x):
            return x


def rank1_drop_first(L: torch.Tensor) -> torch.Tensor:
    """Factor of ``K[1:, 1:]`` from the factor ``L`` of ``K`` by a rank-1 update, ``O(n^2)``.

    ``K[1:, 1:] = L22 L22^T + l21 l21^T``; the update is the classic column sweep, batched
    over outputs, as a Python loop (``b x n x n`` -> ``b x (n-1) x (n-1)``).
    """
    R = L[:, 1:, 1:].transpose(-1, -2).clone()  # upper factor, rows are contiguous
    x = L[:, 1:, 0].clone()
    m = R.shape[-1]
    for k in range(m):
        rkk = R[:, k, k]
        xk = x[:, k]
        r = torch.sqrt(rkk * rkk + xk * xk)
        c = (r / rkk).unsqueeze(-1)
        s = (xk / rkk).unsqueeze(-1)
        R[:, k, k] = r
        if k + 1 < m:
            row = R[:, k, k + 1 :]
            row.add_(s * x[:, k + 1 :]).div_(c)
            x[:, k + 1 :].mul_(c).sub_(s * row)
    return R.transpose(-1, -2)


def bench_updates(cfg: Config, n: int, g: torch.Generator) -> list[UpdateRow]:
    rows = []
    gp = make_online(n, g)
    X0, Y0 = gp.inputs.clone(), gp.targets.clone()
    x1 = gp.inputs[:1].clone()
    with torch.no_grad():
        refresh = measure(gp.gp.refresh, cfg.reps, device="cpu")

        # ---- added: a point the criterion accepts; reset to n points and warm before each call
        cands = [fresh_point(gp, g) for _ in range(cfg.reps + 1)]
        it = iter(cands * 2)

        def reset() -> None:
            gp.gp.set_train_data(X0, Y0)
            gp.gp.refresh()
            gp.predict(x1)

        def add() -> None:
            x = next(it)
            assert gp.observe(x, dynamics(x.unsqueeze(0))[0])

        def add_predict() -> None:
            add()
            gp.predict(x1)

        t_add = measure_with_setup(reset, add, cfg.reps)
        it = iter(cands * 2)
        t_add_p = measure_with_setup(reset, add_predict, cfg.reps)
        rows.append(
            UpdateRow(
                n, "add (block append)", t_add, t_add_p, refresh, refresh.median / t_add_p.median
            )
        )

        # ---- projected: a point within nu of a support point (n stays fixed). Twice: with the
        # factor as refresh() leaves it (LAPACK's column-major layout), and as the online loop
        # leaves it after an append (cholesky_append's torch.cat gives row-major).
        near = X0[torch.randint(n, (cfg.reps + 3,), generator=g)] + 0.1 * NU * SCALES
        for how in ("refresh", "append"):
            reset()
            if how == "append":
                x = cands[0]
                gp.observe(x, dynamics(x.unsqueeze(0))[0])
            pj = iter(list(near) * 4)

            def project(pj=pj) -> None:
                x = next(pj)
                assert not gp.observe(x, dynamics(x.unsqueeze(0))[0])

            def project_predict() -> None:
                project()
                gp.predict(x1)

            t_pr = measure(project, cfg.reps)
            t_pr_p = measure(project_predict, cfg.reps)
            rows.append(
                UpdateRow(
                    n,
                    f"project (eq. 9), factor from {how}",
                    t_pr,
                    t_pr_p,
                    refresh,
                    refresh.median / t_pr_p.median,
                )
            )

        # ---- evicted: at capacity, the oldest point is dropped (factor rebuilt at next call)
        full = OnlineGP(D_IN, D_OUT, nu=NU, scales=SCALES, capacity=n)
        full.add(X0, Y0)
        full.gp.load_state_dict(gp.gp.state_dict())
        ev = iter(cands * 2)

        def reset_full() -> None:
            full.gp.set_train_data(X0, Y0)
            full.gp.refresh()
            full.predict(x1)

        def evict() -> None:
            x = next(ev)
            assert full.observe(x, dynamics(x.unsqueeze(0))[0])

        def evict_predict() -> None:
            evict()
            full.predict(x1)

        t_ev = measure_with_setup(reset_full, evict, cfg.reps)
        ev = iter(cands * 2)
        t_ev_p = measure_with_setup(reset_full, evict_predict, cfg.reps)
        rows.append(
            UpdateRow(
                n,
                "evict oldest + add (refactorises)",
                t_ev,
                t_ev_p,
                refresh,
                refresh.median / t_ev_p.median,
            )
        )

        # ---- reference: the O(n^2) eviction the library does not use (Python column sweep)
        L = gp.gp.factor().L
        ref = torch.linalg.cholesky(L[:, 1:] @ L[:, 1:].transpose(-1, -2))
        assert torch.allclose(rank1_drop_first(L), ref, atol=1e-8)
        t_r1 = measure(lambda: rank1_drop_first(L), max(3, cfg.reps // 5))
        rows.append(
            UpdateRow(
                n,
                "ref: rank-1 drop-first (Python loop)",
                t_r1,
                None,
                refresh,
                refresh.median / t_r1.median,
            )
        )
    return rows


def bench_training(cfg: Config, n: int, g: torch.Generator) -> TrainRow:
    gp = make_online(n, g)
    trainer = HyperparameterTrainer(gp, steps=cfg.train_steps, lr=0.05)
    state = {k: v.clone() for k, v in gp.gp.state_dict().items()}

    def reset() -> None:
        gp.gp.load_state_dict(state)

    t = measure_with_setup(reset, trainer.step, cfg.train_reps, warmup=0)
    return TrainRow(n, cfg.train_steps, t)


def control_rate(seconds: float, fn) -> tuple[float, list[float]]:
    """Call ``fn()`` for ``seconds``; returns ``(calls per second, latencies in s)``."""
    lat = []
    end = time.perf_counter() + seconds
    t_start = time.perf_counter()
    while True:
        t0 = time.perf_counter()
        if t0 >= end:
            break
        fn()
        lat.append(time.perf_counter() - t0)
    return len(lat) / (time.perf_counter() - t_start), lat


def with_background(
    seconds: float, work, fn, switch_interval: float | None = None
) -> tuple[float, list[float]]:
    """:func:`control_rate` of ``fn`` while another thread calls ``work()`` in a loop."""
    stop = threading.Event()

    def loop() -> None:
        with torch.no_grad():
            while not stop.is_set():
                work()

    old = sys.getswitchinterval()
    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    time.sleep(0.2)
    try:
        return control_rate(seconds, fn)
    finally:
        stop.set()
        th.join()
        sys.setswitchinterval(old)


def loop_row(n: int, loop: str, bg: str, rate: float, lat: list[float], swaps: int) -> LoopRow:
    s = sorted(lat)
    p99 = s[min(len(s) - 1, math.ceil(0.99 * len(s)) - 1)]
    return LoopRow(n, loop, bg, rate, summarise(lat).median * 1e3, p99 * 1e3, swaps)


def bench_gil(cfg: Config, n: int, g: torch.Generator) -> list[LoopRow]:
    rows = []
    gp = make_online(n, g)
    state0 = {k: v.clone() for k, v in gp.gp.state_dict().items()}
    s = gp.inputs[0, :2]
    xq = torch.cat([s.expand(41, 2), torch.linspace(-1, 1, 41, dtype=torch.float64)[:, None]], -1)
    near = gp.inputs[torch.randint(n, (4096,), generator=g)] + 0.1 * NU * SCALES
    y_near = dynamics(near)
    counter = [0]

    def predict() -> None:
        gp.predict(xq)

    def predict_observe() -> None:
        i = counter[0] % near.shape[0]
        counter[0] += 1
        gp.predict(xq)
        gp.observe(near[i], y_near[i])

    with torch.no_grad():
        for _ in range(5):
            predict()
        rate, lat = control_rate(cfg.gil_seconds, predict)
        rows.append(loop_row(n, "predict 41 x 3", "none", rate, lat, 0))

        # a background thread of each kind: the trainer's work (fit on a private copy), then two
        # probes that each keep one core busy, one holding the GIL (pure Python), one releasing
        # it (large torch matmuls): their difference is the GIL's share of the slowdown.
        priv = gp.gp.spawn(gp.inputs.clone(), gp.targets.clone())
        big = torch.randn(400, 400, dtype=torch.float64, generator=g)

        def fit_work() -> None:
            priv.fit(steps=cfg.train_steps, lr=0.05)
            priv.load_state_dict(state0)

        def python_work() -> None:
            acc = 0
            for i in range(100_000):
                acc += i * i

        def torch_work() -> None:
            big @ big

        for label, work, interval in (
            ("thread: GaussianProcess.fit", fit_work, None),
            ("same, switchinterval 0.5 ms", fit_work, 5e-4),
            ("thread: pure Python (holds GIL)", python_work, None),
            ("thread: torch matmul (frees GIL)", torch_work, None),
        ):
            rate, lat = with_background(cfg.gil_seconds, work, predict, interval)
            rows.append(loop_row(n, "predict 41 x 3", label, rate, lat, 0))

        # predict + observe (Algorithm 1's per-step GP work)
        rate, lat = control_rate(cfg.gil_seconds, predict_observe)
        rows.append(loop_row(n, "predict + observe (project)", "none", rate, lat, 0))
    return rows


def render_updates(rows: list[UpdateRow]) -> str:
    body = [
        [
            r.n,
            r.case,
            "-" if r.observe is None else r.observe.ms(),
            "-" if r.observe_predict is None else r.observe_predict.ms(),
            r.refresh.ms(),
            "-" if r.speedup is None else f"{r.speedup:.1f}x",
        ]
        for r in rows
    ]
    return table(
        [
            "n",
            "case",
            "observe ms (med / p90)",
            "+ next predict ms",
            "refresh ms",
            "refresh / (obs + pred)",
        ],
        body,
    )


def render_training(rows: list[TrainRow]) -> str:
    body = [[r.n, r.steps, r.round.ms(), fmt_ms(r.round.median / r.steps)] for r in rows]
    return table(["n", "Adam steps", "round ms (med / p90)", "ms / step"], body)


def render_loops(rows: list[LoopRow]) -> str:
    base = {(r.n, r.loop): r.calls_per_s for r in rows if r.background == "none"}
    body = [
        [
            r.n,
            r.loop,
            r.background,
            f"{r.calls_per_s:.0f}",
            f"{r.median_ms:.3f}",
            f"{r.p99_ms:.2f}",
            f"{base[(r.n, r.loop)] / r.calls_per_s:.2f}x",
            r.swaps if r.swaps else "-",
        ]
        for r in rows
    ]
    return table(
        ["n", "control loop", "background", "calls/s", "median ms", "p99 ms", "slowdown", "rounds"],
        body,
    )


def main(argv: list[str] | None = None) -> None:
    cfg, json_path = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    info = machine("cpu")
    g = torch.Generator().manual_seed(cfg.seed)
    print(header(f"OnlineGP updates: d={D_IN} inputs, {D_OUT} outputs, float64, cache warm", info))
    print()
    updates = [r for n in cfg.sizes for r in bench_updates(cfg, n, g)]
    print(render_updates(updates), flush=True)
    print()
    warm = make_online(50, g)  # first-call costs (lazy initialisation in GPyTorch/autograd)
    HyperparameterTrainer(warm, steps=2).step()
    training = [bench_training(cfg, n, g) for n in cfg.sizes]
    print(f"one training round (HyperparameterTrainer.step, {cfg.train_steps} Adam steps)")
    print(render_training(training), flush=True)
    print()
    loops = [r for n in cfg.sizes for r in bench_gil(cfg, n, g)]
    print(f"control-loop throughput with a background thread ({cfg.gil_seconds:g} s each)")
    print(render_loops(loops))
    if json_path:
        write_json(
            json_path,
            {
                "benchmark": "bench_online",
                "machine": info,
                "config": cfg,
                "updates": updates,
                "training": training,
                "loops": loops,
            },
        )


if __name__ == "__main__":
    main()
