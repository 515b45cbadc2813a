"""The blimp experiments' results as files and tables: the Fig. 3 and Fig. 4 CSV columns
(:func:`fig3_columns`, :func:`fig4_columns`, written by :func:`write_csv`) and the Fig. 4 table
over seeds of a ``torchgpvi train blimp`` results file (:func:`adaptation_table`).
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from torchgpvi.envs.blimp import BlimpParams
from torchgpvi.errors import InputValidationError
from torchgpvi.experiments.blimp_results import (
    ADAPTATION_FLIGHTS,
    AdaptationResult,
    OnlineLearningResult,
    recovery_key,
)

__all__ = ["adaptation_table", "write_csv", "fig3_columns", "fig4_columns"]

_FLIGHT_LABELS: dict[str, str] = {
    "projection": "eq. 9 (the paper)",
    "no_projection": "without eq. 9",
    "frozen": "frozen (no learning)",
    "fixed_hyperparameters": "eq. 9, hyperparameters kept",
}


def _median_inf(values: Sequence[float]) -> float:
    """Median with ``nan`` (not recovered) counted as ``+inf``."""
    x = np.array([math.inf if v is None or math.isnan(v) else float(v) for v in values])
    return float(np.median(x)) if x.size else math.nan


def _fmt_s(x: float) -> str:
    return "never" if math.isinf(x) or math.isnan(x) else f"{x:.1f}"


def adaptation_table(results: Mapping[str, Any], goal_m: float = BlimpParams.goal_altitude) -> str:
    """The Fig. 4 table over seeds as Markdown, from a ``torchgpvi train blimp --results`` file.

    One row per flight: how many seeds recovered
    (:func:`~torchgpvi.statistics.recovery_time` finite) and failed (the criterion of
    :func:`~torchgpvi.experiments.blimp_results.adaptation_measures`), the median recovery time
    (a seed that does not recover counts as infinitely late, so the median is "never" when half
    or more do not), and the median (min-max) steady-state errors before and after the change
    and final GP^d sizes, and how many seeds lay on the floor throughout the last window
    (``steady_after_m`` equal to the goal altitude ``goal_m`` within 1 mm); then one row per
    seed.

    Args:
        results: the parsed JSON (``seeds``, ``adaptation.per_seed``).
        goal_m: the goal altitude ``h*`` of the flights (m; the floor is at ``d = h*``).
    """
    seeds = list(results["seeds"])
    per_seed = list(results["adaptation"]["per_seed"])
    if len(per_seed) != len(seeds) or not per_seed:
        raise InputValidationError("results: adaptation.per_seed must hold one entry per seed")
    first = per_seed[0]
    names = [n for n in ADAPTATION_FLIGHTS if not _all_missing(per_seed, n)]

    def col(key: str, name: str) -> list[float]:
        return [math.nan if p[key][name] is None else float(p[key][name]) for p in per_seed]

    def spread(values: list[float], digits: int = 3) -> str:
        x = np.array(values, dtype=float)
        return f"{np.median(x):.{digits}f} ({np.min(x):.{digits}f}-{np.max(x):.{digits}f})"

    lines = [
        f"+{1e3 * first['mass_change_kg']:.0f} g at {first['change_time_s']:.0f} s, "
        f"{len(seeds)} seeds ({seeds[0]}-{seeds[-1]}); recovered = |d| <= {first['band_m']} m for "
        f"{first['hold_s']:.0f} s; steady-state error = mean |d| over {first['window_s']:.0f} s "
        f"(before: the {first['window_s']:.0f} s before the change; after: the last "
        f"{first['window_s']:.0f} s of the flight); failed = after > {first['threshold_m']} m",
        "",
        "| flight | recovered | failed | recovery (s), median | steady-state error before (m) "
        "| after (m) | on the floor at the end | GP^d points at the end |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in names:
        key = recovery_key(n)
        rec = [math.nan if p.get(key) is None else float(p[key]) for p in per_seed]
        recovered = sum(not math.isnan(r) for r in rec)
        failed = sum(bool(p["failed"][n]) for p in per_seed)
        floor = sum(a >= goal_m - 1e-3 for a in col("steady_after_m", n))
        lines.append(
            f"| {_FLIGHT_LABELS[n]} | {recovered}/{len(seeds)} | {failed}/{len(seeds)} | "
            f"{_fmt_s(_median_inf(rec))} | {spread(col('steady_before_m', n))} | "
            f"{spread(col('steady_after_m', n))} | {floor}/{len(seeds)} | "
            f"{spread(col('n_dynamics', n), 0)} |"
        )
    lines += [
        "",
        "| seed | "
        + " | ".join(f"{_FLIGHT_LABELS[n]}: recovery (s) / after (m)" for n in names)
        + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for seed, p in zip(seeds, per_seed):
        cells = []
        for n in names:
            key = recovery_key(n)
            r = math.nan if p.get(key) is None else float(p[key])
            cells.append(f"{_fmt_s(r)} / {float(p['steady_after_m'][n]):.3f}")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _all_missing(per_seed: Sequence[Mapping[str, Any]], name: str) -> bool:
    def missing(v: Any) -> bool:
        return v is None or (isinstance(v, float) and math.isnan(v))

    return all(missing(p["steady_after_m"].get(name)) for p in per_seed)


# ------------------------------------------------------------------------------ CSV, figures
def write_csv(path: str | os.PathLike[str], columns: Mapping[str, Sequence[float]]) -> None:
    """Write equal-length ``columns`` (name -> ``T`` values) as a CSV file with a header row.

    Written to a temporary file in the same folder, then renamed (no half-written files).
    """
    if not columns:
        raise InputValidationError("columns: need at least one column")
    arrays = {k: np.asarray(v).reshape(-1) for k, v in columns.items()}
    lengths = {a.shape[0] for a in arrays.values()}
    if len(lengths) != 1:
        raise InputValidationError(f"columns: unequal lengths {sorted(lengths)}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".csv", dir=folder)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(arrays))
            for row in zip(*arrays.values()):
                w.writerow([_fmt(x) for x in row])
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _fmt(x: Any) -> str:
    if isinstance(x, (np.integer, int)):
        return str(int(x))
    return f"{float(x):.6g}"


def fig3_columns(result: OnlineLearningResult) -> dict[str, np.ndarray]:
    """The Fig. 3 data: ``time_s``, ``altitude_m``, ``velocity_mps``, ``action``,
    ``dp_altitude_m``, ``error_to_dp_m`` (``|h - h_DP|``), ``n_dynamics``, ``n_value``,
    ``step_ms`` (all ``T``)."""
    f, b = result.flight, result.baseline
    return {
        "time_s": f.time,
        "altitude_m": f.altitude,
        "velocity_mps": f.velocity,
        "action": f.actions,
        "dp_altitude_m": b.altitude,
        "error_to_dp_m": np.abs(f.altitude - b.altitude),
        "n_dynamics": f.n_dynamics,
        "n_value": f.n_value,
        "step_ms": f.step_ms,
    }


def fig4_columns(result: AdaptationResult) -> dict[str, np.ndarray]:
    """The Fig. 4 data: ``time_s``, ``extra_mass_kg`` and per flight ``altitude_<name>_m``,
    ``action_<name>``, ``n_dynamics_<name>`` (all ``T``)."""
    first = next(iter(result.flights.values()))
    cols: dict[str, np.ndarray] = {"time_s": first.time, "extra_mass_kg": first.extra_mass}
    for name, f in result.flights.items():
        cols[f"altitude_{name}_m"] = f.altitude
        cols[f"action_{name}"] = f.actions
        cols[f"n_dynamics_{name}"] = f.n_dynamics
    return cols
