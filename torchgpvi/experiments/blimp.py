"""The blimp experiments of the paper (Sec. VII-B/C, Fig. 3 and Fig. 4) as library code.

* **Fig. 3, learning online from scratch** (:func:`run_online_learning`): the agent of
  :func:`~torchgpvi.presets.blimp_agent` flies one continuous run (no resets, the paper ran
  continuously) from rest at ``start_h``, epsilon-greedy, learning from every transition. The
  DP baseline policy (:func:`~torchgpvi.baselines.dp.solve_dp`, the true noise-free model) flies
  the same start in an identically seeded environment (same sensor and process noise draws), and
  the error to the baseline is ``|h_agent(t) - h_DP(t)|`` (m), step by step.
* **Fig. 4, re-learning after a loss of buoyancy** (:func:`run_adaptation`): the learned agent
  (a checkpoint of the Fig. 3 agent) starts at rest at the goal altitude; ``mass_change`` kg are
  added at ``change_time`` s (default :data:`MASS_CHANGE_KG` at :data:`CHANGE_TIME_S`, chosen so
  that the frozen policy fails). Flights from the same checkpoint and the same seed
  (:data:`ADAPTATION_FLIGHTS`): learning with the eq. 9 projection of GP^d (the paper), learning
  without it (observations that are not added to the support set are dropped), the frozen policy
  (no learning), and learning with eq. 9 but GP^d's and GP^v's hyperparameters kept at the
  checkpoint's (no hyperparameter rounds).
* **The failure criterion** (:func:`adaptation_measures`): a flight *fails* when its
  steady-state error, the mean ``|d|`` over the last ``window_s`` (default
  :data:`STEADY_WINDOW_S`) of the flight, exceeds ``threshold_m`` (default
  :data:`FAIL_THRESHOLD_M`). The experiment can tell learning from no learning only when the
  frozen flight fails (:attr:`AdaptationResult.frozen_fails`).

A flight (:func:`fly`) is one continuous :func:`~torchgpvi.rollout.rollout`. The measures, all
on the true (noise-free) state ``d = h* - h``, are in :mod:`torchgpvi.statistics`
(:func:`~torchgpvi.statistics.steady_state_error`, :func:`~torchgpvi.statistics.settling_time`,
:func:`~torchgpvi.statistics.recovery_time`, :func:`~torchgpvi.statistics.integrated_error`;
re-exported here), the figures in :mod:`torchgpvi.plots` (:func:`~torchgpvi.plots.fig3_figure`,
:func:`~torchgpvi.plots.fig4_figure`).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchgpvi._validation import check_int, check_nonnegative, check_positive
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.baselines.dp import DPPolicy, solve_dp
from torchgpvi.envs.blimp import Blimp, BlimpParams
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import evaluate_blimp
from torchgpvi.experiments.blimp_flight import Flight, fly
from torchgpvi.logging import Logger, NullLogger
from torchgpvi.plots import fig3_figure, fig4_figure
from torchgpvi.presets import blimp_agent
from torchgpvi.statistics import (
    integrated_error,
    recovery_time,
    settling_time,
    steady_state_error,
)

__all__ = [
    "Flight",
    "OnlineLearningResult",
    "AdaptationResult",
    "fly",
    "steady_state_error",
    "settling_time",
    "recovery_time",
    "integrated_error",
    "value_update_seconds",
    "run_online_learning",
    "run_adaptation",
    "adaptation_measures",
    "adaptation_table",
    "recovery_key",
    "ADAPTATION_FLIGHTS",
    "MASS_CHANGE_KG",
    "CHANGE_TIME_S",
    "ADAPTATION_DURATION_S",
    "STEADY_WINDOW_S",
    "FAIL_THRESHOLD_M",
    "write_csv",
    "fig3_columns",
    "fig4_columns",
    "fig3_figure",
    "fig4_figure",
]

Policy = Callable[[np.ndarray], np.ndarray]


def value_update_seconds(agent: OnlineValueIteration, repeats: int = 10) -> float:
    """Median wall time (s) of one eq. 8 backup of all GP^v targets (``agent.sweep()``).

    It changes the value targets (``repeats`` further backups): time a copy of the agent.
    """
    repeats = check_int(repeats, "repeats", minimum=1)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        agent.sweep()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


# -------------------------------------------------------------------------------- experiments
@dataclass(frozen=True)
class OnlineLearningResult:
    """Fig. 3: learning altitude control online from scratch.

    Attributes:
        flight: the learning run.
        baseline: the DP policy's flight from the same start with the same noise.
        checkpoint: path of the agent saved after the run (``agent.save``).
        steady_state_error_m: mean ``|d|`` over the last ``steady_state_window_s`` of ``flight``.
        steady_state_window_s: that window (s).
        settling_time_s: :func:`settling_time` of ``flight`` (band ``band_m``, 20 s windows),
            the simulated time after which the learning run holds the goal; ``nan`` if never.
        band_m: the tolerance of ``settling_time_s``.
        baseline_steady_state_error_m: the same measure for ``baseline``.
        mean_error_to_baseline_m: mean ``|h_agent - h_DP|`` over the last window.
        greedy_eval_error_m: :func:`~torchgpvi.evaluation.evaluate_blimp` of the final greedy
            policy (noise-free, ``eval_steps`` steps (default 120 s) from rest at 0.6 m, mean
            ``|d|`` over the last quarter).
        n_dynamics, n_value: support sizes at the end.
        value_update_s: :func:`value_update_seconds` of the final agent (one backup of all GP^v
            targets).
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


@functools.lru_cache(maxsize=4)
def _dp_policy(params: BlimpParams) -> DPPolicy:
    """The discounted DP baseline (``gamma = 0.97``) for the blimp ``params`` (cached: 2 s)."""
    return solve_dp(Blimp(**dataclasses.asdict(params)), gamma=0.97)


def run_online_learning(
    checkpoint: str | os.PathLike[str],
    *,
    seed: int = 0,
    duration_s: float = 300.0,
    start_h: float = 0.6,
    steady_state_window_s: float = 60.0,
    band_m: float = 0.1,
    eval_steps: int = 240,
    env_kwargs: Mapping[str, Any] | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
    baseline: Policy | None = None,
    logger: Logger | None = None,
) -> OnlineLearningResult:
    """Fig. 3: learn altitude control online from scratch in one continuous flight.

    Args:
        checkpoint: where the learned agent is saved (the start of :func:`run_adaptation`).
        seed: seeds the agent (:func:`~torchgpvi.presets.blimp_agent`) and the environment.
        duration_s: simulated flight time (s); ``duration_s / dt`` steps.
        start_h: start altitude (m), at rest.
        steady_state_window_s: final stretch (s) of the steady-state error.
        band_m: tolerance (m) of the settling time.
        eval_steps: length (steps) of the final greedy evaluation run.
        env_kwargs: arguments of :class:`~torchgpvi.envs.Blimp` (default: the defaults).
        agent_overrides: overrides of :func:`~torchgpvi.presets.blimp_agent`.
        baseline: the baseline policy (default: discounted DP, ``gamma = 0.97``, on the true
            model of ``env_kwargs``).
        logger: receives the flight's scalars under ``fig3/`` and the agent's ``time/*`` tags.

    Returns:
        The :class:`OnlineLearningResult`.
    """
    duration_s = check_positive(duration_s, "duration_s")
    check_positive(steady_state_window_s, "steady_state_window_s")
    check_positive(band_m, "band_m")
    eval_steps = check_int(eval_steps, "eval_steps", minimum=1)
    env = Blimp(**dict(env_kwargs or {}))
    steps = max(1, int(round(duration_s / env.params.dt)))
    env = Blimp(**{**env.config(), "max_steps": steps})
    lg = logger if logger is not None else NullLogger()
    agent = blimp_agent(seed, background=False, logger=lg, **dict(agent_overrides or {}))
    try:
        flight = fly(env, steps, agent=agent, seed=seed, start_h=start_h, logger=lg, tag="fig3")
        agent.save(checkpoint)
        greedy = evaluate_blimp(lambda o: agent.act(o, explore=False), env, steps=eval_steps).error
    finally:
        agent.stop_learning()  # not close(): the logger belongs to the caller
    policy = baseline if baseline is not None else _dp_policy(env.params)
    base = fly(env, steps, policy=policy, seed=seed, start_h=start_h)
    timer = _load(checkpoint)
    update_s = value_update_seconds(timer)
    timer.close()
    t, d = flight.time, flight.d
    tail = t > t[-1] - steady_state_window_s
    return OnlineLearningResult(
        flight=flight,
        baseline=base,
        checkpoint=os.fspath(checkpoint),
        steady_state_error_m=steady_state_error(t, d, steady_state_window_s),
        steady_state_window_s=float(steady_state_window_s),
        settling_time_s=settling_time(t, d, band_m),
        band_m=float(band_m),
        baseline_steady_state_error_m=steady_state_error(t, base.d, steady_state_window_s),
        mean_error_to_baseline_m=float(np.mean(np.abs(flight.altitude - base.altitude)[tail])),
        greedy_eval_error_m=float(greedy),
        n_dynamics=int(flight.n_dynamics[-1]),
        n_value=int(flight.n_value[-1]),
        value_update_s=update_s,
        mean_step_ms=float(np.mean(flight.step_ms)),
    )


def _load(checkpoint: str | os.PathLike[str]) -> OnlineValueIteration:
    return OnlineValueIteration.load(checkpoint)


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

_FLIGHT_SETTINGS: dict[str, tuple[dict[str, Any], bool]] = {
    "projection": ({"projection": "posterior"}, True),
    "no_projection": ({"projection": "none"}, True),
    "frozen": ({"projection": "posterior"}, False),
    "fixed_hyperparameters": ({"projection": "posterior", "train_every": 10**9}, True),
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


def run_adaptation(
    checkpoint: str | os.PathLike[str],
    *,
    seed: int = 0,
    duration_s: float = ADAPTATION_DURATION_S,
    change_time_s: float = CHANGE_TIME_S,
    mass_change_kg: float = MASS_CHANGE_KG,
    start_h: float = 2.0,
    band_m: float = 0.1,
    tight_band_m: float = 0.05,
    hold_s: float = 10.0,
    window_s: float = STEADY_WINDOW_S,
    threshold_m: float = FAIL_THRESHOLD_M,
    env_kwargs: Mapping[str, Any] | None = None,
    flights: Sequence[str] = ADAPTATION_FLIGHTS,
    explore: bool = True,
    logger: Logger | None = None,
) -> AdaptationResult:
    """Fig. 4: fly the learned agent through a loss of buoyancy, with and without eq. 9.

    Every flight starts from the same checkpoint and the same environment seed (identical noise
    draws), at rest at ``start_h``; with ``explore`` the agent keeps exploring (epsilon-greedy,
    as in the paper) in all flights, else it flies greedily (the learning flights still learn).
    The agent runs as saved (the deterministic agent of :func:`run_online_learning`).

    Args:
        checkpoint: an agent saved by :func:`run_online_learning` (or ``agent.save``).
        seed: seeds the environment.
        duration_s: simulated time (s) per flight.
        change_time_s: when the mass is added (s).
        mass_change_kg: the added mass (kg).
        start_h: start altitude (m).
        band_m, tight_band_m: recovery tolerances (m).
        hold_s: how long (s) the blimp must stay within a band to count as recovered.
        window_s, threshold_m: the failure criterion (see :func:`adaptation_measures`).
        env_kwargs: further :class:`~torchgpvi.envs.Blimp` arguments.
        flights: which of :data:`ADAPTATION_FLIGHTS` to fly (missing ones give ``nan``).
        explore: epsilon-greedy actions (the paper); ``False``: greedy ones. At +25 g the
            random actions alone defeat every flight (one costs about 10 s of full thrust).
        logger: receives each flight's scalars under ``fig4_<flight>/``.

    Returns:
        The :class:`AdaptationResult`.
    """
    duration_s = check_positive(duration_s, "duration_s")
    change_time_s = check_nonnegative(change_time_s, "change_time_s")
    mass_change_kg = check_positive(mass_change_kg, "mass_change_kg")
    unknown = set(flights) - set(ADAPTATION_FLIGHTS)
    if unknown or not flights:
        raise InputValidationError(
            f"flights: expected a non-empty subset of {ADAPTATION_FLIGHTS}, got {list(flights)}"
        )
    kw = {
        **dict(env_kwargs or {}),
        "mass_change": mass_change_kg,
        "mass_change_time": change_time_s,
    }
    env = Blimp(**kw)
    steps = max(1, int(round(duration_s / env.params.dt)))
    env = Blimp(**{**env.config(), "max_steps": steps})
    lg = logger if logger is not None else NullLogger()
    out: dict[str, Flight] = {}
    for name in ADAPTATION_FLIGHTS:
        if name not in flights:
            continue
        overrides, learn = _FLIGHT_SETTINGS[name]
        agent = OnlineValueIteration.load(checkpoint, **overrides)
        try:
            out[name] = fly(
                env,
                steps,
                agent=agent,
                learn=learn,
                explore=explore,
                seed=seed,
                start_h=start_h,
                logger=lg,
                tag=f"fig4_{name}",
            )
        finally:
            agent.close()
    return adaptation_measures(
        out,
        change_time_s=change_time_s,
        mass_change_kg=mass_change_kg,
        band_m=band_m,
        tight_band_m=tight_band_m,
        hold_s=hold_s,
        window_s=window_s,
        threshold_m=threshold_m,
    )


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


def recovery_key(flight: str) -> str:
    """The results-file key of a Fig. 4 flight's recovery time: ``recovery_s`` (with eq. 9, the
    paper's flight), ``recovery_s_without_projection``, else ``recovery_s_<flight>``."""
    return {"projection": "recovery_s", "no_projection": "recovery_s_without_projection"}.get(
        flight, f"recovery_s_{flight}"
    )


def adaptation_table(results: Mapping[str, Any], goal_m: float = BlimpParams.goal_altitude) -> str:
    """The Fig. 4 table over seeds as Markdown, from a ``torchgpvi train blimp --results`` file.

    One row per flight: how many seeds recovered (:func:`recovery_time` finite) and failed
    (the criterion of :func:`adaptation_measures`), the median recovery time (a seed that does
    not recover counts as infinitely late, so the median is "never" when half or more do not),
    and the median (min-max) steady-state errors before and after the change and final GP^d
    sizes, and how many seeds lay on the floor throughout the last window (``steady_after_m``
    equal to the goal altitude ``goal_m`` within 1 mm); then one row per seed.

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
