"""The results of the blimp experiments (Fig. 3, Fig. 4) and the Fig. 4 failure criterion.

* :class:`OnlineLearningResult`: what :func:`~torchgpvi.experiments.blimp.run_online_learning`
  measured (Fig. 3).
* :class:`AdaptationResult` and :func:`adaptation_measures`: the Fig. 4 measures of flights
  through a mass change: a flight *fails* when its steady-state error, the mean ``|d|`` over the
  last ``window_s`` (default :data:`STEADY_WINDOW_S`) of the flight, exceeds ``threshold_m``
  (default :data:`FAIL_THRESHOLD_M`).
* The Fig. 4 defaults (:data:`MASS_CHANGE_KG`, :data:`CHANGE_TIME_S`, ...), the flights
  (:data:`ADAPTATION_FLIGHTS`) and the results-file keys of their recovery times
  (:func:`recovery_key`).

The runs are in :mod:`torchgpvi.experiments.blimp`, the files and tables of their results in
:mod:`torchgpvi.experiments.blimp_report`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchgpvi._validation import check_nonnegative, check_positive
from torchgpvi.errors import InputValidationError
from torchgpvi.experiments.blimp_flight import Flight
from torchgpvi.statistics import (
    integrated_error,
    recovery_time,
    steady_state_error,
)

__all__ = [
    "OnlineLearningResult",
    "AdaptationResult",
    "adaptation_measures",
    "recovery_key",
    "ADAPTATION_FLIGHTS",
    "MASS_CHANGE_KG",
    "CHANGE_TIME_S",
    "ADAPTATION_DURATION_S",
    "STEADY_WINDOW_S",
    "FAIL_THRESHOLD_M",
]

MASS_CHANGE_KG: float = 0.025
"""The default added mass (kg): +25 g, so that holding 2 m needs a thrust of about 0.89 instead of
0.08. Chosen so that the frozen policy fails (steady-state error above :data:`FAIL_THRESHOLD_M`):
at the +10 g first tried it recovered as fast as the learning flights, at +20 g and +22 g it
still held within 0.2 m on one of three checkpoints (``docs/experiments.md``)."""
CHANGE_TIME_S: float = 40.0
"""When the mass is added (s; the paper's 40 s)."""
ADAPTATION_DURATION_S: float = 160.0
"""Length of each Fig. 4 flight (s): 120 s after the change."""
STEADY_WINDOW_S: float = 40.0
"""The stretch (s) over which the steady-state errors before and after the change are averaged."""
FAIL_THRESHOLD_M: float = 0.2
"""A flight whose steady-state error after the change exceeds this (m) has failed."""

ADAPTATION_FLIGHTS: tuple[str, ...] = (
    "projection",
    "no_projection",
    "frozen",
    "fixed_hyperparameters",
)
"""The Fig. 4 flights: learning with eq. 9, learning without it (``projection="none"``), no
learning, and learning with eq. 9 while both GPs keep the checkpoint's hyperparameters."""


@dataclass(frozen=True)
class OnlineLearningResult:
    """Fig. 3: learning altitude control online from scratch.

    Attributes:
        flight: the learning run.
        baseline: the DP policy's flight from the same start with the same noise.
        checkpoint: path of the agent saved after the run (``agent.save``).
        steady_state_error_m: mean ``|d|`` over the last ``steady_state_window_s`` of ``flight``.
        steady_state_window_s: that window (s).
        settling_time_s: :func:`~torchgpvi.statistics.settling_time` of ``flight`` (band
            ``band_m``, 20 s windows), the simulated time after which the learning run holds
            the goal; ``nan`` if never.
        band_m: the tolerance of ``settling_time_s``.
        baseline_steady_state_error_m: the same measure for ``baseline``.
        mean_error_to_baseline_m: mean ``|h_agent - h_DP|`` over the last window.
        greedy_eval_error_m: :func:`~torchgpvi.evaluation.evaluate_blimp` of the final greedy
            policy (noise-free, ``eval_steps`` steps (default 120 s) from rest at 0.6 m, mean
            ``|d|`` over the last quarter).
        n_dynamics, n_value: support sizes at the end.
        value_update_s: :func:`~torchgpvi.experiments.blimp.value_update_seconds` of the final
            agent (one backup of all GP^v targets).
        mean_step_ms: mean wall time of ``act`` + ``observe``.
    """

    flight: Flight
    baseline: Flight
    checkpoint: str
    steady_state_error_m: float
    steady_state_window_s: float
    settling_time_s: float
    band_m: float
    baseline_steady_state_error_m: float
    mean_error_to_baseline_m: float
    greedy_eval_error_m: float
    n_dynamics: int
    n_value: int
    value_update_s: float
    mean_step_ms: float

    def summary(self) -> dict[str, float | int | str]:
        """The scalar results (JSON-ready)."""
        return {
            "steady_state_error_m": self.steady_state_error_m,
            "steady_state_window_s": self.steady_state_window_s,
            "settling_time_s": self.settling_time_s,
            "settling_band_m": self.band_m,
            "baseline_steady_state_error_m": self.baseline_steady_state_error_m,
            "mean_error_to_baseline_m": self.mean_error_to_baseline_m,
            "greedy_eval_error_m": self.greedy_eval_error_m,
            "n_dynamics": self.n_dynamics,
            "n_value": self.n_value,
            "value_update_s": self.value_update_s,
            "mean_step_ms": self.mean_step_ms,
            "duration_s": float(len(self.flight) * (self.flight.time[1] - self.flight.time[0]))
            if len(self.flight) > 1
            else 0.0,
        }


@dataclass(frozen=True)
class AdaptationResult:
    """Fig. 4: re-learning after the mass change, from one learned checkpoint.

    Every ``dict`` attribute maps a flight name (of :data:`ADAPTATION_FLIGHTS`) to its measure;
    flights that were not flown give ``nan`` (``False`` in ``failed``). All measures are on the
    true state ``d = h* - h`` (m).

    Attributes:
        flights: the flights flown, by name.
        change_time_s, mass_change_kg: the change.
        band_m, tight_band_m, hold_s: the recovery tolerances and the hold time.
        window_s: the averaging stretch of the steady-state errors (s).
        threshold_m: the failure threshold of ``steady_after_m`` (m).
        recovery_s: :func:`recovery_time` after the change: seconds until ``|d| <= band_m``
            holds for ``hold_s`` (``nan``: not within the flight).
        recovery_tight_s: the same within ``tight_band_m``.
        steady_before_m: mean ``|d|`` over the ``window_s`` before the change (from the start
            if the change comes earlier; ``nan`` for a change at 0 s).
        steady_after_m: mean ``|d|`` over the last ``window_s`` of the flight
            (:func:`steady_state_error`).
        failed: ``steady_after_m > threshold_m``.
        iae_ms: integrated ``|d|`` after the change (m s).
        max_error_m: largest ``|d|`` after the change (m).
        offset_m: mean ``d`` over the last ``window_s`` (m, positive = below the goal).
        n_dynamics: final GP^d support size.
    """

    flights: dict[str, Flight]
    change_time_s: float
    mass_change_kg: float
    band_m: float
    tight_band_m: float
    hold_s: float
    window_s: float
    threshold_m: float
    recovery_s: dict[str, float]
    recovery_tight_s: dict[str, float]
    steady_before_m: dict[str, float]
    steady_after_m: dict[str, float]
    failed: dict[str, bool]
    iae_ms: dict[str, float]
    max_error_m: dict[str, float]
    offset_m: dict[str, float]
    n_dynamics: dict[str, int]

    @property
    def frozen_fails(self) -> bool:
        """Whether the frozen flight failed: only then can the experiment tell adaptation from
        none."""
        return bool(self.failed["frozen"])

    def summary(self) -> dict[str, Any]:
        """The scalar results (JSON-ready): ``recovery_s``, ``recovery_s_without_projection``,
        ``recovery_s_frozen`` and ``recovery_s_fixed_hyperparameters`` (band ``band_m``;
        :func:`recovery_key`), the settings of the change and the criterion, and every measure
        per flight."""
        out: dict[str, Any] = {
            **{
                recovery_key(f): self.recovery_s[f]
                for f in ("projection", "no_projection", "frozen", "fixed_hyperparameters")
            },
            "frozen_fails": self.frozen_fails,
            "change_time_s": self.change_time_s,
            "mass_change_kg": self.mass_change_kg,
            "band_m": self.band_m,
            "tight_band_m": self.tight_band_m,
            "hold_s": self.hold_s,
            "window_s": self.window_s,
            "threshold_m": self.threshold_m,
        }
        for name in (
            "recovery_tight_s",
            "steady_before_m",
            "steady_after_m",
            "failed",
            "iae_ms",
            "max_error_m",
            "offset_m",
            "n_dynamics",
        ):
            out[name] = dict(getattr(self, name))
        return out


def adaptation_measures(
    flights: Mapping[str, Flight],
    *,
    change_time_s: float,
    mass_change_kg: float,
    band_m: float = 0.1,
    tight_band_m: float = 0.05,
    hold_s: float = 10.0,
    window_s: float = STEADY_WINDOW_S,
    threshold_m: float = FAIL_THRESHOLD_M,
) -> AdaptationResult:
    """The Fig. 4 measures of ``flights`` (the failure criterion and the recovery times).

    Args:
        flights: flights by name (a subset of :data:`ADAPTATION_FLIGHTS`), each through the
            change at ``change_time_s``.
        change_time_s: when the mass was added (s).
        mass_change_kg: the added mass (kg; recorded only).
        band_m, tight_band_m: recovery tolerances (m).
        hold_s: how long (s) the blimp must stay within a band to count as recovered.
        window_s: the stretch (s) of the steady-state errors before and after the change.
        threshold_m: a flight fails when its steady-state error after the change exceeds this.

    Returns:
        The :class:`AdaptationResult`.

    Raises:
        InputValidationError: for a bad argument or an unknown flight name.
    """
    change_time_s = check_nonnegative(change_time_s, "change_time_s")
    check_positive(band_m, "band_m")
    check_positive(tight_band_m, "tight_band_m")
    check_nonnegative(hold_s, "hold_s")
    window_s = check_positive(window_s, "window_s")
    threshold_m = check_positive(threshold_m, "threshold_m")
    unknown = set(flights) - set(ADAPTATION_FLIGHTS)
    if unknown or not flights:
        raise InputValidationError(
            f"flights: expected a non-empty subset of {ADAPTATION_FLIGHTS}, got {list(flights)}"
        )

    def per(fn: Callable[[Flight], float]) -> dict[str, float]:
        return {n: (fn(flights[n]) if n in flights else math.nan) for n in ADAPTATION_FLIGHTS}

    def before(f: Flight) -> float:
        sel = (f.time >= change_time_s - window_s) & (f.time < change_time_s)
        return float(np.mean(np.abs(f.d[sel]))) if sel.any() else math.nan

    def after(f: Flight) -> np.ndarray:
        return f.time > f.time[-1] - window_s

    steady_after = per(lambda f: steady_state_error(f.time, f.d, window_s))
    return AdaptationResult(
        flights=dict(flights),
        change_time_s=float(change_time_s),
        mass_change_kg=float(mass_change_kg),
        band_m=float(band_m),
        tight_band_m=float(tight_band_m),
        hold_s=float(hold_s),
        window_s=float(window_s),
        threshold_m=float(threshold_m),
        recovery_s=per(lambda f: recovery_time(f.time, f.d, change_time_s, band_m, hold_s)),
        recovery_tight_s=per(
            lambda f: recovery_time(f.time, f.d, change_time_s, tight_band_m, hold_s)
        ),
        steady_before_m=per(before),
        steady_after_m=steady_after,
        failed={n: bool(n in flights and steady_after[n] > threshold_m) for n in steady_after},
        iae_ms=per(lambda f: integrated_error(f.time, f.d, change_time_s)),
        max_error_m=per(lambda f: float(np.max(np.abs(f.d[f.time >= change_time_s]), initial=0))),
        offset_m=per(lambda f: float(np.mean(f.d[after(f)]))),
        n_dynamics={n: int(f.n_dynamics[-1]) for n, f in flights.items()},
    )


def recovery_key(flight: str) -> str:
    """The results-file key of a Fig. 4 flight's recovery time: ``recovery_s`` (with eq. 9, the
    paper's flight), ``recovery_s_without_projection``, else ``recovery_s_<flight>``."""
    return {"projection": "recovery_s", "no_projection": "recovery_s_without_projection"}.get(
        flight, f"recovery_s_{flight}"
    )
