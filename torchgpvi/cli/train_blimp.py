"""``torchgpvi train blimp``: the paper's blimp experiments, online altitude learning (Fig. 3)
and re-learning after a loss of buoyancy (Fig. 4: +25 g at 40 s, a change the frozen policy does
not recover from; with and without the eq. 9 projection, frozen, and with eq. 9 but the
checkpoint's hyperparameters).

``results.json`` (rewritten after every seed) holds the medians over seeds (``nan`` where a seed
is ``nan``; for a yes/no measure, the number of seeds with yes), ``per_seed`` (one summary per
seed) and ``by_seed`` (the same numbers as lists in seed order, e.g.
``adaptation.by_seed.recovery_s_frozen``); ``--table FILE`` prints the Fig. 4 table of such a
file and flies nothing.

The run folder ``<logdir>/<name>__Blimp__<seed>__<time>/`` holds ``config.json``,
``results.json``, the checkpoints ``agent_seed<k>.pt``, the figures of the first seed
(``fig3_learning.csv``/``.png``, ``fig4_mass_change.csv``/``.png``; PNGs with matplotlib) and
one TensorBoard run per seed (``seed<k>/``).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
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
    check_writable_file,
    hparams,
    output_folder,
    plain_args,
    run_command,
    save_figures,
    write_json,
)
from torchgpvi.config import AgentConfig
from torchgpvi.experiments.blimp_results import (
    ADAPTATION_DURATION_S,
    ADAPTATION_FLIGHTS,
    CHANGE_TIME_S,
    FAIL_THRESHOLD_M,
    MASS_CHANGE_KG,
    STEADY_WINDOW_S,
)
from torchgpvi.presets import BLIMP

__all__ = ["TrainBlimp", "main", "run"]

ENV = "Blimp"

Flight = Literal["projection", "no_projection", "frozen", "fixed_hyperparameters"]


@dataclass(frozen=True)
class TrainBlimp(RunArgs):
    """The paper's blimp experiments: learn altitude control online (Fig. 3), then re-learn
    after a loss of buoyancy (Fig. 4), with and without the eq. 9 projection, and frozen."""

    repeats: int = 1
    """run seeds seed .. seed+repeats-1 (>= 1); results are medians over them"""
    out: str | None = None
    """folder of the figures and checkpoints (None: the run folder)"""
    results: str | None = None
    """the measured numbers as JSON (None: <run folder>/results.json)"""
    duration: float = 300.0
    """simulated seconds of online learning, Fig. 3 (s, > 0)"""
    start_h: float = 0.6
    """start altitude of the learning (m)"""
    eval_steps: int = 240
    """steps of the final greedy, noise-free evaluation run (0.5 s each, >= 1)"""
    adaptation_duration: float = ADAPTATION_DURATION_S
    """simulated seconds of each Fig. 4 flight (s)"""
    change_time: float = CHANGE_TIME_S
    """time of the mass change within a Fig. 4 flight (s, < adaptation-duration)"""
    mass_change: float = MASS_CHANGE_KG
    """added mass (kg, > 0)"""
    steady_window: float = STEADY_WINDOW_S
    """the steady-state errors before and after the change average |d| over this many seconds"""
    fail_threshold: float = FAIL_THRESHOLD_M
    """a Fig. 4 flight fails when its steady-state error after the change exceeds this (m)"""
    flights: tuple[Flight, ...] = ADAPTATION_FLIGHTS  # type: ignore[assignment]
    """the Fig. 4 flights"""
    adaptation_explore: bool = True
    """the Fig. 4 flights act epsilon-greedily like the paper's (--no-adaptation-explore: greedily,
    the learning flights still learning)"""
    table: str | None = None
    """print the Fig. 4 table of this results file (written by --results) and fly nothing"""
    agent: AgentConfig = BLIMP
    """the agent: the blimp preset (torchgpvi.presets.BLIMP; state (d, v) in m, m/s, thrust
    command in [-1, 1]); any field can be changed; --agent.seed is replaced by --seed"""


def check(args: TrainBlimp) -> None:
    """Every check that can fail, before any work (:class:`CLIError`)."""
    check_min(args.seed, "--seed", 0, "a seed")
    check_min(args.repeats, "--repeats", 1, "the number of seeds")
    check_min(args.eval_steps, "--eval-steps", 1, "evaluation steps")
    for flag, v in (
        ("--duration", args.duration),
        ("--adaptation-duration", args.adaptation_duration),
        ("--steady-window", args.steady_window),
    ):
        if not v > 0:
            raise CLIError(f"{flag} {v}: must be > 0 (simulated seconds)")
    for flag, v in (("--mass-change", args.mass_change), ("--fail-threshold", args.fail_threshold)):
        if not v > 0:
            raise CLIError(f"{flag} {v}: must be > 0")
    if not args.flights:
        raise CLIError("--flights: name at least one flight")
    if not 0 <= args.change_time < args.adaptation_duration:
        raise CLIError(
            f"--change-time {args.change_time}: must lie in [0, --adaptation-duration "
            f"{args.adaptation_duration})"
        )
    check_device(args.device)
    check_cpu_only(
        args.device, "the blimp experiments run on cpu only (two 2-D GPs of a few hundred points)"
    )
    check_writable_dir(args.logdir, "--logdir")
    if args.out is not None:
        check_writable_dir(args.out, "--out")
    if args.results is not None:
        check_writable_file(args.results, "--results")


def _median(values: list[Any]) -> Any:
    if all(isinstance(v, dict) for v in values):
        return {k: _median([v[k] for v in values]) for k in values[0]}
    if all(isinstance(v, bool) for v in values):
        return sum(values)
    if all(isinstance(v, (int, float)) for v in values):
        finite = [float(v) for v in values if not math.isnan(float(v))]
        return statistics.median(finite) if len(finite) == len(values) else math.nan
    return values[0]


def _write_results(
    path: str | Path,
    seeds: list[int],
    settings: dict[str, Any],
    online: list[dict[str, Any]],
    adaptation: list[dict[str, Any]],
) -> None:
    """The results file of the seeds done so far (rewritten after every seed, so that an
    interrupted run keeps what it measured)."""
    write_json(
        path,
        {
            "seeds": seeds,
            "settings": settings,
            "online": {**_median(online), "per_seed": online, "by_seed": _by_seed(online)},
            "adaptation": {
                **_median(adaptation),
                "per_seed": adaptation,
                "by_seed": _by_seed(adaptation),
            },
        },
    )


def _by_seed(values: list[Any]) -> Any:
    """Per-seed summaries -> the same keys with lists (nested dicts stay dicts)."""
    if all(isinstance(v, dict) for v in values):
        return {k: _by_seed([v[k] for v in values]) for k in values[0]}
    return list(values)


def _plotted(result: Any) -> Any:
    """``result`` with the three flights of the paper's comparison, which Fig. 4 draws (with
    eq. 9, without, frozen); the ``fixed_hyperparameters`` flight is in the CSV and the JSON
    (:func:`torchgpvi.plots.fig4_figure` draws it too when given)."""
    keep = ("projection", "no_projection", "frozen")
    return dataclasses.replace(
        result, flights={k: v for k, v in result.flights.items() if k in keep}
    )


def _print_table(path: str) -> int:
    import json

    from torchgpvi.experiments.blimp_report import adaptation_table

    try:
        data = json.loads(Path(path).read_text())
        text = adaptation_table(data)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CLIError(f"--table {path}: not a results file of this command ({exc})") from exc
    print(text)
    return 0


def run(args: TrainBlimp) -> int:
    """The command's body (after parsing)."""
    if args.table is not None:
        return _print_table(args.table)
    check(args)
    import torch

    from torchgpvi import plots
    from torchgpvi.presets import blimp_config

    torch.set_num_threads(1)
    folder = RunFolder(args.logdir, args.name or "train", ENV, args.seed)
    overrides = agent_overrides(args.agent, BLIMP)
    plain = plain_args(args, args.agent.replace(seed=args.seed), folder)
    seeds = list(range(args.seed, args.seed + args.repeats))
    with folder.starting():
        blimp_config(**overrides)  # a bad setting fails here, before any flight
        out = output_folder(folder, args.out)
        write_json(folder / "config.json", plain)
    results = args.results or folder / "results.json"
    images = plots.available()
    progress = Progress(len(seeds), "seed", args.progress)
    online, adaptation = [], []
    try:
        for seed in seeds:
            res3, res4, s3, s4 = _fly_seed(args, seed, out, folder, overrides, plain)
            online.append(s3)
            adaptation.append(s4)
            _write_results(results, seeds[: len(online)], plain, online, adaptation)
            if seed == args.seed:
                _write_figures(out, res3, res4, images)
            progress.update(1)
            progress.status(steady_m=f"{s3['steady_state_error_m']:.3f}")
            progress.line(f"{_seed_line(seed, s3, s4)}  ETA {progress.eta()}")
    finally:
        progress.close()
    if args.repeats > 1:
        print(_median_line(seeds, _median(online), _median(adaptation)), flush=True)
    print(
        f"run folder: {folder.path}; figures in {out}" + ("" if images else " (CSV only, no PNG)")
    )
    return 0


def _fly_seed(
    args: TrainBlimp,
    seed: int,
    out: Path,
    folder: RunFolder,
    overrides: dict[str, Any],
    plain: dict[str, Any],
) -> tuple[Any, Any, dict[str, Any], dict[str, Any]]:
    """Fig. 3 and Fig. 4 of one seed, logged to ``<run folder>/seed<k>/`` with its HParams;
    the two results and their summaries."""
    from torchgpvi.experiments import blimp as experiment
    from torchgpvi.logging import TensorBoardLogger

    logger = TensorBoardLogger(folder / f"seed{seed}")
    try:
        res3 = experiment.run_online_learning(
            out / f"agent_seed{seed}.pt",
            seed=seed,
            duration_s=args.duration,
            start_h=args.start_h,
            eval_steps=args.eval_steps,
            agent_overrides=overrides,
            logger=logger,
        )
        res4 = experiment.run_adaptation(
            out / f"agent_seed{seed}.pt",
            seed=seed,
            duration_s=args.adaptation_duration,
            change_time_s=args.change_time,
            mass_change_kg=args.mass_change,
            window_s=args.steady_window,
            threshold_m=args.fail_threshold,
            flights=args.flights,
            explore=args.adaptation_explore,
            logger=logger,
        )
        s3, s4 = res3.summary(), res4.summary()
        logger.record_hparams(
            {**hparams(plain), "seed": seed},
            {
                "hparams/steady_state_error_m": s3["steady_state_error_m"],
                "hparams/settling_time_s": s3["settling_time_s"],
                "hparams/recovery_s": s4["recovery_s"],
            },
        )
        logger.dump(0)
    finally:
        logger.close()
    return res3, res4, s3, s4


def _write_figures(out: Path, res3: Any, res4: Any, images: bool) -> None:
    """The first seed's figures: Fig. 3 and Fig. 4 as CSV and, with matplotlib, PNG."""
    from torchgpvi import plots
    from torchgpvi.experiments.blimp_report import fig3_columns, fig4_columns, write_csv

    write_csv(out / "fig3_learning.csv", fig3_columns(res3))
    write_csv(out / "fig4_mass_change.csv", fig4_columns(res4))
    if images:
        save_figures(
            out,
            {
                "fig3_learning.png": lambda: plots.fig3_figure(res3),
                "fig4_mass_change.png": lambda: plots.fig4_figure(_plotted(res4)),
            },
        )


def _seed_line(seed: int, s3: dict[str, Any], s4: dict[str, Any]) -> str:
    """One seed's figures in one line (``s3``, ``s4``: the Fig. 3 and Fig. 4 summaries)."""
    return (
        f"seed {seed}: steady-state error {s3['steady_state_error_m']:.4f} m (last "
        f"{s3['steady_state_window_s']:.0f} s), settled (20-s mean |d| <= "
        f"{s3['settling_band_m']} m) after {s3['settling_time_s']:.1f} s, DP "
        f"{s3['baseline_steady_state_error_m']:.4f} m, |D^d| {s3['n_dynamics']}, |D^v| "
        f"{s3['n_value']}, value update {1e3 * s3['value_update_s']:.1f} ms; recovery "
        f"(|d| <= {s4['band_m']} m for {s4['hold_s']:.0f} s) {s4['recovery_s']:.1f} s "
        f"with eq. 9, {s4['recovery_s_without_projection']:.1f} s without, "
        f"{s4['recovery_s_frozen']:.1f} s frozen, "
        f"{s4['recovery_s_fixed_hyperparameters']:.1f} s with fixed hyperparameters; "
        f"steady-state error after the change (last {s4['window_s']:.0f} s) "
        + " / ".join(f"{v:.3f}" for v in s4["steady_after_m"].values())
        + f" m (frozen fails: {s4['frozen_fails']})"
    )


def _median_line(seeds: list[int], m3: dict[str, Any], m4: dict[str, Any]) -> str:
    """The medians over ``seeds`` in one line (``m3``, ``m4``: medians of the summaries)."""
    return (
        f"median over seeds {seeds}: steady-state error {m3['steady_state_error_m']:.4f} m, "
        f"settled after {m3['settling_time_s']:.1f} s, recovery {m4['recovery_s']:.1f} s "
        f"with eq. 9, {m4['recovery_s_without_projection']:.1f} s without, "
        f"{m4['recovery_s_frozen']:.1f} s frozen; steady-state error after the change "
        + " / ".join(f"{v:.3f}" for v in m4["steady_after_m"].values())
        + " m"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi train blimp [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi train blimp", TrainBlimp, run, argv)
