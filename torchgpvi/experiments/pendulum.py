"""The paper's pendulum experiments (Sec. VII-A, Fig. 1 and Fig. 2) as library code.

* **Fig. 1**, the learning curve: for each :class:`Setting` (e.g. several sparsification
  thresholds ``nu_dynamics``), every seed learns online for some episodes with an evaluation run
  after each (:func:`~torchgpvi.evaluation.evaluate_pendulum`: greedy, noise-free, from
  ``[-pi, 0]``, error ``sum phi_t^2`` over 50 states). :func:`run_learning_curves` returns one
  :class:`LearningCurve` per setting (``seeds x episodes`` arrays), :func:`summarize` the median
  and quartiles per episode (:mod:`torchgpvi.statistics`). The reference lines are the DP optimum
  (:func:`optimal_run`) and the GPDP baseline over seeds
  (:func:`~torchgpvi.baselines.gpdp.run_gpdp_seeds`).
* **Fig. 2**, the angle during learning: :func:`angle_traces` takes the evaluation runs after
  episodes ``1..E`` of one seed, next to the DP optimal trajectory.

Seeds (and GPDP seeds) can run in parallel processes (``jobs``), one torch thread each. With
``jobs=1`` everything runs in the calling process, which keeps its own torch thread setting.
The CSV writers need only the standard library; the figures are in :mod:`torchgpvi.plots`
(:func:`~torchgpvi.plots.learning_curve_figure`, :func:`~torchgpvi.plots.angle_figure`; they need
matplotlib). The GPDP and statistics names this module exported before are re-exported here.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchgpvi.baselines.gpdp import (
    GPDPRun,
    GPDPSummary,
    run_gpdp,
    run_gpdp_seeds,
    summarize_gpdp,
)
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM, EvalResult
from torchgpvi.experiments.pendulum_curves import (
    BALANCED_FACTOR,
    CurveSummary,
    LearningCurve,
    SeedRun,
    Setting,
    curve_results,
    nu_settings,
    run_learning_curves,
    run_seed,
    summarize,
)
from torchgpvi.plots import angle_figure, learning_curve_figure
from torchgpvi.presets import gpdp_agent
from torchgpvi.statistics import episode_quartiles, from_episode_median

__all__ = [
    "OPTIMAL_ERROR",
    "BALANCED_FACTOR",
    "Setting",
    "nu_settings",
    "SeedRun",
    "LearningCurve",
    "CurveSummary",
    "GPDPRun",
    "GPDPSummary",
    "AngleTraces",
    "episode_quartiles",
    "run_seed",
    "run_learning_curves",
    "curve_results",
    "summarize",
    "from_episode_median",
    "gpdp_agent",
    "run_gpdp",
    "run_gpdp_seeds",
    "summarize_gpdp",
    "optimal_run",
    "angle_traces",
    "format_curve_table",
    "format_gpdp_table",
    "write_curve_csv",
    "write_angle_csv",
    "learning_curve_figure",
    "angle_figure",
    "summaries_from_results",
]

OPTIMAL_ERROR = PENDULUM_OPTIMUM
""":data:`torchgpvi.evaluation.PENDULUM_OPTIMUM` (finite-horizon DP on the true model)."""

DT = 0.1
"""The pendulum's control period (s): evaluation states are ``DT`` apart."""


# --------------------------------------------------------------------------- Fig. 2
def optimal_run() -> EvalResult:
    """The evaluation run of the finite-horizon DP policy on the true model (error ~112.35)."""
    from torchgpvi.baselines import solve_dp
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum

    return evaluate_pendulum(solve_dp(PaperPendulum()))


@dataclass(frozen=True)
class AngleTraces:
    """Fig. 2's data: the angle in the evaluation runs after successive episodes of one seed.

    Attributes:
        setting: the setting's name.
        seed: the seed.
        time: ``T`` times ``0, 0.1, ..`` (s).
        phi: ``E x T`` angles (rad, wrapped to ``[-pi, pi)`` as the environment reports them);
            row ``e`` is the evaluation after episode ``e + 1``.
        errors: ``E`` evaluation errors of those runs.
        optimal_phi: ``T`` angles of the DP optimal run, or ``None``.
    """

    setting: str
    seed: int
    time: np.ndarray
    phi: np.ndarray
    errors: np.ndarray
    optimal_phi: np.ndarray | None = None


def angle_traces(curve: LearningCurve, seed: int, optimal: EvalResult | None = None) -> AngleTraces:
    """Collect :class:`AngleTraces` for ``seed`` of ``curve``.

    Args:
        curve: a learning curve holding ``seed``.
        seed: which run.
        optimal: the DP run (:func:`optimal_run`); its first ``T`` angles are kept.

    Raises:
        InputValidationError: naming ``curve``, ``seed`` or ``optimal``.
    """
    if not isinstance(curve, LearningCurve):
        raise InputValidationError(f"curve: expected a LearningCurve, got {type(curve).__name__}")
    states = curve.eval_states(seed)  # E x T x 2
    phi = states[..., 0]
    t = np.arange(phi.shape[1]) * DT
    opt = None
    if optimal is not None:
        opt = np.asarray(optimal.states, dtype=float)[:, 0]
        if opt.shape[0] < phi.shape[1]:
            raise InputValidationError(
                f"optimal: {opt.shape[0]} states, fewer than the {phi.shape[1]} evaluated"
            )
        opt = opt[: phi.shape[1]]
    run = next(r for r in curve.runs if r.seed == seed)
    errors = np.array([r.eval_error for r in run.records])
    return AngleTraces(curve.setting.name, seed, t, phi, errors, opt)


# --------------------------------------------------------------------------- tables and CSV
CURVE_HEADER = (
    f"{'ep':>3} {'q25':>8} {'median':>8} {'q75':>8} {'median/opt':>10} {'balanced':>8} "
    f"{'|D^d|':>6} {'|D^v|':>6} {'ms/step':>8}"
)


def format_curve_table(summary: CurveSummary) -> str:
    """The per-episode table of ``benchmarks/learning_curve.py`` (header line included)."""
    lines = [CURVE_HEADER]
    for row in summary.rows():
        lines.append(
            f"{row['episode']:>3} {row['q25']:8.1f} {row['median']:8.1f} {row['q75']:8.1f} "
            f"{row['ratio']:10.3f} {row['balanced']:>5}/{summary.n_seeds:<2} "
            f"{row['n_dynamics']:6.0f} {row['n_value']:6.0f} {row['step_ms']:8.1f}"
        )
    return "\n".join(lines)


def format_gpdp_table(summary: GPDPSummary, optimum: float = OPTIMAL_ERROR) -> str:
    """One line per GPDP seed, then the median and quartiles."""
    lines = [
        f"{'seed':>4} {'error':>8} {'error/opt':>9} {'sweeps':>6} {'converged':>9} "
        f"{'bound':>8} {'s':>6}"
    ]
    for r in summary.runs:
        lines.append(
            f"{r.seed:>4} {r.eval_error:8.1f} {r.eval_error / optimum:9.3f} {r.sweeps:>6} "
            f"{'yes' if r.converged else 'no':>9} {r.error_bound:8.1e} {r.seconds:6.1f}"
        )
    lines.append(
        f"median {summary.median:.1f} ({summary.median / optimum:.3f} x opt), "
        f"quartiles {summary.q25:.1f} .. {summary.q75:.1f}"
    )
    return "\n".join(lines)


CURVE_COLUMNS = (
    "episode",
    "setting",
    "median",
    "q25",
    "q75",
    "ratio",
    "balanced",
    "n_seeds",
    "n_dynamics",
    "n_value",
    "step_ms",
)
"""Columns of :func:`write_curve_csv` (``ratio`` = median / optimum; support sizes and step
times are medians over seeds)."""


def write_curve_csv(path: str | os.PathLike[str], summaries: Sequence[CurveSummary]) -> None:
    """Fig. 1's data: one row per (setting, episode), columns :data:`CURVE_COLUMNS`."""
    if not summaries:
        raise InputValidationError("summaries: expected at least one CurveSummary")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
        w.writeheader()
        for s in summaries:
            for row in s.rows():
                w.writerow({"setting": s.setting, **row})


def write_angle_csv(path: str | os.PathLike[str], traces: AngleTraces) -> None:
    """Fig. 2's data: columns ``time_s``, ``dp_optimal`` (if any), ``episode_1 .. episode_E``
    (the angle in rad, one row per time step)."""
    cols = ["time_s"] + (["dp_optimal"] if traces.optimal_phi is not None else [])
    cols += [f"episode_{e + 1}" for e in range(traces.phi.shape[0])]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for j, t in enumerate(traces.time):
            row = [f"{t:.1f}"]
            if traces.optimal_phi is not None:
                row.append(repr(float(traces.optimal_phi[j])))
            row += [repr(float(v)) for v in traces.phi[:, j]]
            w.writerow(row)


def summaries_from_results(
    results: dict,
) -> tuple[list[CurveSummary], GPDPSummary | None]:
    """The Fig. 1 data of a ``torchgpvi reproduce pendulum`` results file (its
    ``summary.json``, loaded): one :class:`CurveSummary` per setting and the GPDP summary, so
    the figure can be drawn again from the file (:func:`learning_curve_figure`) without
    rerunning anything.

    Raises:
        InputValidationError: naming ``results`` if it is not such a file.
    """
    try:
        opt = float(results["optimum"])
        out = []
        for name, st in results["settings"].items():
            rows = st["episodes"]

            def col(key: str, rows: list = rows) -> np.ndarray:
                return np.array([r[key] for r in rows], float)

            out.append(
                CurveSummary(
                    setting=name,
                    n_seeds=int(rows[0]["n_seeds"]),
                    optimum=opt,
                    episodes=col("episode").astype(int),
                    q25=col("q25"),
                    median=col("median"),
                    q75=col("q75"),
                    ratio=col("ratio"),
                    balanced=col("balanced").astype(int),
                    n_dynamics=col("n_dynamics"),
                    n_value=col("n_value"),
                    step_ms=col("step_ms"),
                )
            )
        g = results.get("gpdp")
        gpdp = None
        if g is not None:
            runs = tuple(GPDPRun(**{**r, "eval_states": np.zeros((0, 2))}) for r in g["runs"])
            gpdp = GPDPSummary(runs, float(g["q25"]), float(g["median"]), float(g["q75"]))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputValidationError(
            f"results: not a reproduce-pendulum summary.json ({type(exc).__name__}: {exc})"
        ) from exc
    return out, gpdp
