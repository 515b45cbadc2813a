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
    agent_overrides,
    check_cpu_only,
    check_device,
    check_min,
    check_writable_dir,
    output_folder,
    plain_args,
    run_command,
    save_figures,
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
    check_cpu_only(args.device, "the figures run in cpu worker processes")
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
    ov = agent_overrides(args.agent, PENDULUM)
    actions = dict(ov.pop("actions", {}))
    selection = actions.pop("selection", PENDULUM.actions.selection)
    if actions:
        ov["actions"] = actions
    return ov, selection


def run(args: ReproducePendulum) -> int:
    """The command's body (after parsing)."""
    check(args)
    import torch

    from torchgpvi import _parallel
    from torchgpvi.experiments import pendulum as ex

    torch.set_num_threads(1)
    _parallel.use_backend(args.backend, args.ray_address)
    t_start = time.perf_counter()
    folder = RunFolder(args.logdir, args.name or "reproduce", ENV, args.seed)
    seeds = list(range(args.seed, args.seed + args.repeats))
    agent_settings, selection = _overrides(args)
    plain = plain_args(args, args.agent, folder)
    with folder.starting():
        settings = ex.nu_settings(args.nu, action_selection=selection, **agent_settings)
        out = output_folder(folder, args.out)
        write_json(folder / "config.json", plain)
    optimal = ex.optimal_run()
    optimum = optimal.error
    print(f"DP optimum: {optimum:.3f}", flush=True)
    t0 = time.perf_counter()
    curves = _learning_curves(args, settings, seeds, folder)
    seconds = {"learning_curves": time.perf_counter() - t0}
    summaries = [ex.summarize(c, optimum) for c in curves]
    t0 = time.perf_counter()
    gpdp = _gpdp(args, _gpdp_settings(agent_settings))
    seconds["gpdp"] = time.perf_counter() - t0 if gpdp is not None else 0.0
    traces = ex.angle_traces(_fig2_curve(args, curves), _fig2_seed(args), optimal)
    _print_tables(args, summaries, curves, gpdp, optimum)
    written = _write_figures(out, summaries, traces, gpdp, optimum)
    seconds["total"] = time.perf_counter() - t_start
    summary = _summary(plain, optimum, summaries, curves, gpdp, traces, seconds, written)
    write_json(os.path.join(out, "summary.json"), summary)
    print(
        f"\nwrote {', '.join(written)}, summary.json to {out} "
        f"({summary['seconds']['total']:.0f} s); TensorBoard runs in {folder.path}"
    )
    return 0


def _gpdp_settings(agent_settings: dict[str, Any]) -> dict[str, Any]:
    """GPDP's agent changes: the agent's, except the nu thresholds and ``value.preload``."""
    gpdp = {k: v for k, v in agent_settings.items() if k not in ("dynamics", "value")}
    for sec in ("dynamics", "value"):
        rest = {k: v for k, v in agent_settings.get(sec, {}).items() if k not in ("nu", "preload")}
        if rest:
            gpdp[sec] = rest
    return gpdp


def _learning_curves(
    args: ReproducePendulum, settings: Any, seeds: list[int], folder: RunFolder
) -> list[Any]:
    """Fig. 1's learning curves, one line of progress per setting x seed."""
    from torchgpvi.experiments import pendulum as ex

    progress = Progress(len(settings) * len(seeds), "run", args.progress)

    def on_run(r: ex.SeedRun) -> None:
        progress.update(1)
        last = r.records[-1]
        progress.status(last_error=f"{last.eval_error:.1f}")
        progress.line(
            f"  {r.setting} seed {r.seed}: last error {last.eval_error:.1f}, {r.seconds:.0f} s, "
            f"ETA {progress.eta()}"
        )

    try:
        return ex.run_learning_curves(
            settings, seeds, args.episodes, jobs=args.jobs, logdir=folder.path, on_run=on_run
        )
    finally:
        progress.close()


def _gpdp(args: ReproducePendulum, gpdp_settings: dict[str, Any]) -> Any:
    """GPDP over ``--gpdp-seeds`` seeds, one line per seed (``None``: no GPDP seeds)."""
    if not args.gpdp_seeds:
        return None
    from torchgpvi.baselines.gpdp import run_gpdp_seeds

    return run_gpdp_seeds(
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


def _fig2_curve(args: ReproducePendulum, curves: list[Any]) -> Any:
    """The learning curve of Fig. 2's setting (``--fig2-setting``; default 0.2 if in ``--nu``,
    else the first)."""
    fig2_nu = args.fig2_setting
    if fig2_nu is None:
        fig2_nu = 0.2 if 0.2 in args.nu else args.nu[0]
    return curves[list(args.nu).index(fig2_nu)]


def _fig2_seed(args: ReproducePendulum) -> int:
    """The seed of Fig. 2's run (``--fig2-seed``; default ``--seed``)."""
    return args.seed if args.fig2_seed is None else args.fig2_seed


def _print_tables(
    args: ReproducePendulum, summaries: list[Any], curves: list[Any], gpdp: Any, optimum: float
) -> None:
    """One learning-curve table per setting, and GPDP's."""
    from torchgpvi.experiments import pendulum as ex
    from torchgpvi.statistics import from_episode_median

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


def _write_figures(
    out: Path, summaries: list[Any], traces: Any, gpdp: Any, optimum: float
) -> list[str]:
    """Fig. 1 and Fig. 2 as CSV and, with matplotlib, PNG; the names written."""
    from torchgpvi import plots
    from torchgpvi.experiments import pendulum as ex

    ex.write_curve_csv(os.path.join(out, "fig1_learning_curve.csv"), summaries)
    ex.write_angle_csv(os.path.join(out, "fig2_angle.csv"), traces)
    written = ["fig1_learning_curve.csv", "fig2_angle.csv"]
    if not plots.available():
        print("matplotlib not installed: CSV files only (pip install torchgpvi[plot])")
        return written
    return written + save_figures(
        out,
        {
            "fig1_learning_curve.png": lambda: plots.learning_curve_figure(
                summaries, optimum=optimum, gpdp=gpdp
            ),
            "fig2_angle.png": lambda: plots.angle_figure(traces),
        },
    )


def _summary(
    plain: dict[str, Any],
    optimum: float,
    summaries: list[Any],
    curves: list[Any],
    gpdp: Any,
    traces: Any,
    seconds: dict[str, float],
    written: list[str],
) -> dict[str, Any]:
    """``summary.json``: the arguments, every curve and GPDP run, Fig. 2, times, machine."""
    import torch

    from torchgpvi.statistics import from_episode_median

    return {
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
        "seconds": seconds,
        "machine": {"python": platform.python_version(), "torch": torch.__version__},
        "files": written + ["summary.json"],
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi reproduce pendulum [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi reproduce pendulum", ReproducePendulum, run, argv)
