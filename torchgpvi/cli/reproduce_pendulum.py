"""``torchgpvi reproduce pendulum``: the paper's pendulum figures over seeds, Fig. 1 (learning
curves over seeds and sparsification thresholds, with the DP optimum and GPDP) and Fig. 2 (the
angle during learning).

Writes into the run folder ``<logdir>/<name>__PaperPendulum-v0__<seed>__<time>/`` (or
``--out``): ``config.json``, ``fig1_learning_curve.csv``, ``fig2_angle.csv``, ``summary.json``
(the results) and, with matplotlib, ``fig1_learning_curve.png`` and ``fig2_angle.png``; one
TensorBoard run per setting x seed (``<setting>__seed<k>/``). The experiment lives in
:mod:`torchgpvi.experiments.pendulum`.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from torchgpvi.cli.common import (
    CLIError,
    Progress,
    RunArgs,
    RunFolder,
    check_device,
    check_min,
    check_writable_dir,
    config_overrides,
    run_command,
    write_json,
)
from torchgpvi.config import AgentConfig
from torchgpvi.presets import PENDULUM

__all__ = ["ReproducePendulum", "main", "run"]

ENV = "PaperPendulum-v0"


@dataclass(frozen=True)
class ReproducePendulum(RunArgs):
    """Reproduce the paper's pendulum figures: Fig. 1 (learning curves over seeds and
    sparsification thresholds, with the DP optimum and GPDP) and Fig. 2 (the angle during
    learning)."""

    repeats: int = 5
    """seeds per setting: seed .. seed+repeats-1 (>= 1)"""
    episodes: int = 10
    """learning episodes per run, 5 s each (>= 1)"""
    nu: tuple[float, ...] = (0.1, 0.2, 0.5)
    """nu_dynamics values, one learning curve each (the preset: 0.2)"""
    gpdp_seeds: int = 5
    """GPDP seeds 0 .. N-1 (0: no GPDP)"""
    gpdp_states: int = 400
    """GPDP's sampled states (the paper: 400)"""
    gpdp_sweeps: int = 3000
    """GPDP's value-iteration limit (sweeps; it stops at a change per sweep below 1e-6)"""
    fig2_setting: float | None = None
    """nu of the Fig. 2 run (None: 0.2 if in --nu, else the first)"""
    fig2_seed: int | None = None
    """seed of the Fig. 2 run (None: --seed)"""
    jobs: int = 1
    """worker processes (one torch thread each)"""
    backend: Literal["process", "ray"] = "process"
    """the runs on a local pool of --jobs processes or as Ray tasks (pip install torchgpvi[ray])"""
    ray_address: str | None = None
    """Ray cluster as ray.init takes it, e.g. auto (None: RAY_ADDRESS, else a local instance)"""
    out: str | None = None
    """output folder (None: the run folder)"""
    agent: AgentConfig = PENDULUM
    """the agent of every run (the pendulum preset; --nu sets agent.dynamics.nu per curve;
    GPDP's agent takes the changes too, except the nu thresholds and value.preload)"""


def check(args: ReproducePendulum) -> None:
    """Every check that can fail, before any work (:class:`CLIError`)."""
    check_min(args.seed, "--seed", 0, "the first seed")
    for flag, v, what in (
        ("--repeats", args.repeats, "seeds per setting"),
        ("--episodes", args.episodes, "learning episodes per run"),
        ("--jobs", args.jobs, "worker processes"),
        ("--gpdp-states", args.gpdp_states, "GPDP's states"),
        ("--gpdp-sweeps", args.gpdp_sweeps, "GPDP's sweeps"),
    ):
        check_min(v, flag, 1, what)
    check_min(args.gpdp_seeds, "--gpdp-seeds", 0, "GPDP seeds")
    if not args.nu:
        raise CLIError("--nu: give at least one value")
    if len(set(args.nu)) != len(args.nu):
        raise CLIError(f"--nu {' '.join(map(str, args.nu))}: values must be distinct")
    if args.fig2_setting is not None and args.fig2_setting not in args.nu:
        raise CLIError(f"--fig2-setting {args.fig2_setting}: must be one of --nu")
    seeds = range(args.seed, args.seed + args.repeats)
    if args.fig2_seed is not None and args.fig2_seed not in seeds:
        raise CLIError(
            f"--fig2-seed {args.fig2_seed}: must be one of the seeds "
            f"{seeds.start}..{seeds.stop - 1}"
        )
    check_device(args.device)
    if args.device != "cpu":
        raise CLIError(
            f"--device {args.device}: the figures run in cpu worker processes; use --device cpu"
        )
    check_writable_dir(args.logdir, "--logdir")
    if args.out is not None:
        check_writable_dir(args.out, "--out")
    if args.ray_address is not None and args.backend != "ray":
        raise CLIError(f"--ray-address {args.ray_address}: only with --backend ray")
    if args.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise CLIError("--backend ray: ray is not installed; pip install 'torchgpvi[ray]'")


def _overrides(args: ReproducePendulum) -> tuple[dict[str, Any], str]:
    """The agent's changes from the preset as settings, and the action selection."""
    ov = config_overrides(args.agent, PENDULUM)
    ov.pop("seed", None)
    actions = dict(ov.pop("actions", {}))
    selection = actions.pop("selection", PENDULUM.actions.selection)
    if actions:
        ov["actions"] = actions
    return ov, selection


def run(args: ReproducePendulum) -> int:
    """The command's body (after parsing)."""
    check(args)
    import torch

    from torchgpvi import _parallel, plots
    from torchgpvi.baselines.gpdp import run_gpdp_seeds
    from torchgpvi.experiments import pendulum as ex
    from torchgpvi.statistics import from_episode_median

    torch.set_num_threads(1)
    _parallel.use_backend(args.backend, args.ray_address)
    t_start = time.perf_counter()
    folder = RunFolder(args.logdir, args.name or "reproduce", ENV, args.seed)
    seeds = list(range(args.seed, args.seed + args.repeats))
    agent_settings, selection = _overrides(args)
    plain = {**dataclasses.asdict(args), "agent": args.agent.to_dict(), "run_dir": str(folder.path)}
    with folder.starting():
        settings = ex.nu_settings(args.nu, action_selection=selection, **agent_settings)
        out = folder.path if args.out is None else Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(folder / "config.json", plain)
    gpdp_settings = {k: v for k, v in agent_settings.items() if k not in ("dynamics", "value")}
    for sec in ("dynamics", "value"):
        rest = {k: v for k, v in agent_settings.get(sec, {}).items() if k not in ("nu", "preload")}
        if rest:
            gpdp_settings[sec] = rest

    optimal = ex.optimal_run()
    optimum = optimal.error
    print(f"DP optimum: {optimum:.3f}", flush=True)
    progress = Progress(len(settings) * len(seeds), "run", args.progress)

    def on_run(r: ex.SeedRun) -> None:
        progress.update(1)
        last = r.records[-1]
        progress.status(last_error=f"{last.eval_error:.1f}")
        progress.line(
            f"  {r.setting} seed {r.seed}: last error {last.eval_error:.1f}, {r.seconds:.0f} s, "
            f"ETA {progress.eta()}"
        )

    t0 = time.perf_counter()
    try:
        curves = ex.run_learning_curves(
            settings, seeds, args.episodes, jobs=args.jobs, logdir=folder.path, on_run=on_run
        )
    finally:
        progress.close()
    curve_seconds = time.perf_counter() - t0
    summaries = [ex.summarize(c, optimum) for c in curves]

    gpdp, gpdp_seconds = None, 0.0
    if args.gpdp_seeds:
        t0 = time.perf_counter()
        gpdp = run_gpdp_seeds(
            list(range(args.gpdp_seeds)),
            jobs=args.jobs,
            n_states=args.gpdp_states,
            max_sweeps=args.gpdp_sweeps,
            **gpdp_settings,
            on_run=lambda r: print(
                f"  GPDP seed {r.seed}: error {r.eval_error:.1f}, {r.sweeps} sweeps "
                f"({'converged' if r.converged else 'not converged'}), {r.seconds:.0f} s",
                flush=True,
            ),
        )
        gpdp_seconds = time.perf_counter() - t0

    fig2_nu = args.fig2_setting
    if fig2_nu is None:
        fig2_nu = 0.2 if 0.2 in args.nu else args.nu[0]
    fig2_seed = args.seed if args.fig2_seed is None else args.fig2_seed
    fig2_curve = curves[list(args.nu).index(fig2_nu)]
    traces = ex.angle_traces(fig2_curve, fig2_seed, optimal)

    preload = args.agent.value.preload
    for s, c in zip(summaries, curves):
        print(
            f"\npendulum learning curve: {s.n_seeds} seeds, {s.setting}, {preload} value "
            f"points; optimum {optimum:.3f}; median from episode 5: "
            + (f"{from_episode_median(c.errors, 5) / optimum:.3f} x" if c.episodes >= 5 else "n/a")
        )
        print(ex.format_curve_table(s))
    if gpdp is not None:
        print(f"\nGPDP over {len(gpdp.runs)} seeds ({args.gpdp_states} states):")
        print(ex.format_gpdp_table(gpdp, optimum))

    ex.write_curve_csv(os.path.join(out, "fig1_learning_curve.csv"), summaries)
    ex.write_angle_csv(os.path.join(out, "fig2_angle.csv"), traces)
    written = ["fig1_learning_curve.csv", "fig2_angle.csv"]
    if plots.available():
        import matplotlib.pyplot as plt

        fig = plots.learning_curve_figure(summaries, optimum=optimum, gpdp=gpdp)
        fig.savefig(os.path.join(out, "fig1_learning_curve.png"), dpi=120)
        plt.close(fig)
        fig = plots.angle_figure(traces)
        fig.savefig(os.path.join(out, "fig2_angle.png"), dpi=120)
        plt.close(fig)
        written += ["fig1_learning_curve.png", "fig2_angle.png"]
    else:
        print("matplotlib not installed: CSV files only (pip install torchgpvi[plot])")

    summary = {
        "args": plain,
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
    write_json(os.path.join(out, "summary.json"), summary)
    print(
        f"\nwrote {', '.join(written)}, summary.json to {out} "
        f"({summary['seconds']['total']:.0f} s); TensorBoard runs in {folder.path}"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi reproduce pendulum [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi reproduce pendulum", ReproducePendulum, run, argv)
