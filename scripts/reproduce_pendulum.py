#!/usr/bin/env python
"""Reproduce the paper's pendulum figures: Fig. 1 (learning curves over seeds and sparsification
thresholds, with the DP optimum and GPDP) and Fig. 2 (the angle during learning).

    python scripts/reproduce_pendulum.py --seeds 5 --episodes 10 --nu 0.1 0.2 0.5 \\
        --gpdp-seeds 5 --jobs 1 --out results/pendulum --logdir runs/reproduce

Writes into ``--out``: ``fig1_learning_curve.csv``, ``fig2_angle.csv``, ``summary.json`` and,
if matplotlib is installed, ``fig1_learning_curve.png`` and ``fig2_angle.png``. Prints the
per-setting tables and the GPDP table. Thin by design: the experiment lives in
:mod:`torchgpvi.experiments.pendulum`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import torch

from torchgpvi import plots
from torchgpvi.baselines.gpdp import run_gpdp_seeds
from torchgpvi.errors import InputValidationError
from torchgpvi.experiments import pendulum as ex
from torchgpvi.statistics import from_episode_median


@dataclass(frozen=True)
class Args:
    seeds: int = field(default=5, metadata={"help": "seeds 0 .. N-1 per setting"})
    episodes: int = field(default=10, metadata={"help": "learning episodes per run"})
    nu: tuple[float, ...] = field(
        default=(0.1, 0.2, 0.5),
        metadata={"help": "nu_dynamics values, one learning curve each (default 0.2 = preset)"},
    )
    gpdp_seeds: int = field(default=5, metadata={"help": "GPDP seeds 0 .. N-1 (0: no GPDP)"})
    gpdp_states: int = field(default=400, metadata={"help": "GPDP's sampled states (paper 400)"})
    gpdp_sweeps: int = field(default=150, metadata={"help": "GPDP's value-iteration limit"})
    value_points: int = field(
        default=200,
        metadata={"help": "value support states preloaded per agent (preset 200)"},
    )
    set: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "KEY=VALUE (VALUE in JSON) agent setting for every run, repeatable, e.g. "
            "--set gamma=0.98; GPDP's agent takes them too, except value_points and the "
            "nu thresholds"
        },
    )
    fig2_setting: float | None = field(
        default=None,
        metadata={
            "help": "nu of the Fig. 2 run (default: the first of --nu equal to 0.2, else the first)"
        },
    )
    fig2_seed: int = field(default=0, metadata={"help": "seed of the Fig. 2 run"})
    jobs: int = field(default=1, metadata={"help": "worker processes (one torch thread each)"})
    out: str = field(default="results/pendulum", metadata={"help": "output folder"})
    logdir: str | None = field(
        default=None, metadata={"help": "TensorBoard folder, one run per setting x seed"}
    )


def overrides(args: Args) -> dict[str, Any]:
    """The agent settings of ``--value-points`` and ``--set``."""
    out: dict[str, Any] = {"value_points": args.value_points}
    for kv in args.set:
        key, sep, value = kv.partition("=")
        if not sep:
            raise ValueError(f"expected KEY=VALUE, got {kv!r}")
        out[key] = json.loads(value)
    return out


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        doc = f.metadata.get("help", "")
        if f.name == "nu":
            p.add_argument(flag, type=float, nargs="+", default=list(f.default), help=doc)
        elif f.name == "set":
            p.add_argument(flag, action="append", default=[], metavar="KEY=VALUE", help=doc)
        elif f.name == "fig2_setting":
            p.add_argument(flag, type=float, default=None, help=doc)
        else:
            typ = {"int": int, "float": float}.get(str(f.type), str)
            p.add_argument(flag, type=typ, default=f.default, help=doc)
    ns = vars(p.parse_args(argv))
    ns["nu"] = tuple(ns["nu"])
    ns["set"] = tuple(ns["set"])
    args = Args(**ns)
    try:
        ex.nu_settings(args.nu, **overrides(args))
    except (InputValidationError, ValueError) as exc:
        p.error(f"--set/--nu: {exc}")
    for name in ("seeds", "episodes", "jobs"):
        if getattr(args, name) < 1:
            p.error(f"--{name}: must be >= 1")
    if args.gpdp_seeds < 0:
        p.error("--gpdp-seeds: must be >= 0")
    if args.fig2_setting is not None and args.fig2_setting not in args.nu:
        p.error("--fig2-setting: must be one of --nu")
    if not 0 <= args.fig2_seed < args.seeds:
        p.error("--fig2-seed: must be one of the seeds 0 .. seeds-1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    t_start = time.perf_counter()
    seeds = list(range(args.seeds))
    agent_settings = overrides(args)
    settings = ex.nu_settings(args.nu, **agent_settings)
    skip = ("value_points", "nu_dynamics", "nu_value")
    gpdp_settings = {k: v for k, v in agent_settings.items() if k not in skip}

    optimal = ex.optimal_run()
    optimum = optimal.error
    print(f"DP optimum: {optimum:.3f}", flush=True)

    def progress(run: ex.SeedRun) -> None:
        last = run.records[-1]
        print(
            f"  {run.setting} seed {run.seed}: last error {last.eval_error:.1f}, "
            f"{run.seconds:.0f} s",
            flush=True,
        )

    t0 = time.perf_counter()
    curves = ex.run_learning_curves(
        settings, seeds, args.episodes, jobs=args.jobs, logdir=args.logdir, on_run=progress
    )
    curve_seconds = time.perf_counter() - t0
    summaries = [ex.summarize(c, optimum) for c in curves]

    gpdp = None
    gpdp_seconds = 0.0
    if args.gpdp_seeds:
        t0 = time.perf_counter()
        gpdp = run_gpdp_seeds(
            list(range(args.gpdp_seeds)),
            jobs=args.jobs,
            n_states=args.gpdp_states,
            max_sweeps=args.gpdp_sweeps,
            **gpdp_settings,
            on_run=lambda r: print(
                f"  GPDP seed {r.seed}: error {r.eval_error:.1f}, {r.sweeps} sweeps, "
                f"{r.seconds:.0f} s",
                flush=True,
            ),
        )
        gpdp_seconds = time.perf_counter() - t0

    fig2_nu = args.fig2_setting
    if fig2_nu is None:
        fig2_nu = 0.2 if 0.2 in args.nu else args.nu[0]
    fig2_curve = curves[list(args.nu).index(fig2_nu)]
    traces = ex.angle_traces(fig2_curve, args.fig2_seed, optimal)

    extra = f", --set {' '.join(args.set)}" if args.set else ""
    for s, c in zip(summaries, curves):
        print(
            f"\npendulum learning curve: {s.n_seeds} seeds, {s.setting}, "
            f"{args.value_points} value points{extra}; optimum {optimum:.3f}; "
            f"median from episode 5: "
            + (f"{from_episode_median(c.errors, 5) / optimum:.3f} x" if c.episodes >= 5 else "n/a")
        )
        print(ex.format_curve_table(s))
    if gpdp is not None:
        print(f"\nGPDP over {len(gpdp.runs)} seeds ({args.gpdp_states} states):")
        print(ex.format_gpdp_table(gpdp, optimum))

    ex.write_curve_csv(os.path.join(args.out, "fig1_learning_curve.csv"), summaries)
    ex.write_angle_csv(os.path.join(args.out, "fig2_angle.csv"), traces)
    written = ["fig1_learning_curve.csv", "fig2_angle.csv"]
    if plots.available():
        import matplotlib.pyplot as plt

        fig = plots.learning_curve_figure(summaries, optimum=optimum, gpdp=gpdp)
        fig.savefig(os.path.join(args.out, "fig1_learning_curve.png"), dpi=120)
        plt.close(fig)
        fig = plots.angle_figure(traces)
        fig.savefig(os.path.join(args.out, "fig2_angle.png"), dpi=120)
        plt.close(fig)
        written += ["fig1_learning_curve.png", "fig2_angle.png"]
    else:
        print("matplotlib not installed: CSV files only (pip install torchgpvi[plot])")

    summary = {
        "args": dataclasses.asdict(args),
        "optimum": optimum,
        "settings": {
            s.setting: {
                "overrides": dict(c.setting.overrides),
                "seeds": list(c.seeds),
                "errors": c.errors.tolist(),
                "episodes": s.rows(),
                "median_from_episode_5": (
                    from_episode_median(c.errors, 5) if c.episodes >= 5 else None
                ),
                "seconds": [r.seconds for r in c.runs],
            }
            for s, c in zip(summaries, curves)
        },
        "gpdp": None
        if gpdp is None
        else {
            "median": gpdp.median,
            "q25": gpdp.q25,
            "q75": gpdp.q75,
            "runs": [
                {k: v for k, v in dataclasses.asdict(r).items() if k != "eval_states"}
                for r in gpdp.runs
            ],
        },
        "fig2": {"setting": traces.setting, "seed": traces.seed, "errors": traces.errors.tolist()},
        "seconds": {
            "learning_curves": curve_seconds,
            "gpdp": gpdp_seconds,
            "total": time.perf_counter() - t_start,
        },
        "machine": {"python": platform.python_version(), "torch": torch.__version__},
        "files": written + ["summary.json"],
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(
        f"\nwrote {', '.join(written)}, summary.json to {args.out} "
        f"({summary['seconds']['total']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
