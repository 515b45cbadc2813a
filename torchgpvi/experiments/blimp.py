"""The blimp experiments of the paper (Sec. VII-B/C, Fig. 3 and Fig. 4) as library code.

* **Fig. 3, learning online from scratch** (:func:`run_online_learning`): the agent of
  :func:`~torchgpvi.presets.blimp_agent` flies one continuous run (no resets, the paper ran
  continuously) from rest at ``start_h``, epsilon-greedy, learning from every transition. The
  DP baseline policy (:func:`~torchgpvi.baselines.dp.solve_dp`, the true noise-free model) flies
  the same start in an identically seeded environment (same sensor and process noise draws), and
  the error to the baseline is ``|h_agent(t) - h_DP(t)|`` (m), step by step.
* **Fig. 4, re-learning after a loss of buoyancy** (:func:`run_adaptation`): the learned agent
  (a checkpoint of the Fig. 3 agent) starts at rest at the goal altitude; ``mass_change`` kg are
  added at ``change_time`` s. Three flights from the same checkpoint and the same seed: learning
  with the eq. 9 projection of GP^d (the paper), learning without it (observations that are not
  added to the support set are dropped), and the frozen policy (no learning).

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


def _load(checkpoint: str | os.PathLike[str], projection: str = "posterior"):
    return OnlineValueIteration.load(checkpoint, projection=projection)


@dataclass(frozen=True)
class AdaptationResult:
    """Fig. 4: re-learning after the mass change, from one learned checkpoint.

    The ``*_s`` measures are :func:`recovery_time` after ``change_time_s`` (``nan`` if the
    blimp does not recover within the flight); ``iae_*`` are :func:`integrated_error` from the
    change to the end (m s); ``offset_*`` the mean ``d`` over the last 20 s (m, positive =
    below the goal).

    Attributes:
        flights: ``{"projection", "no_projection", "frozen"}`` flights (learning with eq. 9,
            learning without it, no learning).
        change_time_s, mass_change_kg: the change.
        band_m, tight_band_m, hold_s: the recovery tolerances and the hold time.
        recovery_s: per flight, back within ``band_m``.
        recovery_tight_s: per flight, back within ``tight_band_m``.
        iae_ms: per flight, integrated ``|d|`` after the change (m s).
        max_error_m: per flight, largest ``|d|`` after the change (m).
        offset_m: per flight, mean ``d`` over the last 20 s (m).
        n_dynamics: per flight, final GP^d support size.
    """

    flights: dict[str, Flight]
    change_time_s: float
    mass_change_kg: float
    band_m: float
    tight_band_m: float
    hold_s: float
    recovery_s: dict[str, float]
    recovery_tight_s: dict[str, float]
    iae_ms: dict[str, float]
    max_error_m: dict[str, float]
    offset_m: dict[str, float]
    n_dynamics: dict[str, int]

    def summary(self) -> dict[str, Any]:
        """The scalar results (JSON-ready): ``recovery_s`` and ``recovery_s_without_projection``
        (band ``band_m``), and every measure per flight."""
        out: dict[str, Any] = {
            "recovery_s": self.recovery_s["projection"],
            "recovery_s_without_projection": self.recovery_s["no_projection"],
            "recovery_s_frozen": self.recovery_s["frozen"],
            "change_time_s": self.change_time_s,
            "mass_change_kg": self.mass_change_kg,
            "band_m": self.band_m,
            "tight_band_m": self.tight_band_m,
            "hold_s": self.hold_s,
        }
        for name in ("recovery_tight_s", "iae_ms", "max_error_m", "offset_m", "n_dynamics"):
            out[name] = dict(getattr(self, name))
        return out


ADAPTATION_FLIGHTS: tuple[str, ...] = ("projection", "no_projection", "frozen")


def run_adaptation(
    checkpoint: str | os.PathLike[str],
    *,
    seed: int = 0,
    duration_s: float = 120.0,
    change_time_s: float = 40.0,
    mass_change_kg: float = 0.010,
    start_h: float = 2.0,
    band_m: float = 0.1,
    tight_band_m: float = 0.05,
    hold_s: float = 10.0,
    env_kwargs: Mapping[str, Any] | None = None,
    flights: Sequence[str] = ADAPTATION_FLIGHTS,
    logger: Logger | None = None,
) -> AdaptationResult:
    """Fig. 4: fly the learned agent through a loss of buoyancy, with and without eq. 9.

    Every flight starts from the same checkpoint and the same environment seed (identical noise
    draws), at rest at ``start_h``; the agent keeps exploring (epsilon-greedy) in all flights.

    Args:
        checkpoint: an agent saved by :func:`run_online_learning` (or ``agent.save``).
        seed: seeds the environment.
        duration_s: simulated time (s) per flight.
        change_time_s: when the mass is added (s).
        mass_change_kg: the added mass (kg; the paper's +10 g).
        start_h: start altitude (m).
        band_m, tight_band_m: recovery tolerances (m).
        hold_s: how long (s) the blimp must stay within a band to count as recovered.
        env_kwargs: further :class:`~torchgpvi.envs.Blimp` arguments.
        flights: which of ``"projection"``, ``"no_projection"``, ``"frozen"`` to fly (the
            summary needs ``"projection"`` and ``"no_projection"``; missing ones give ``nan``).
        logger: receives each flight's scalars under ``fig4_<flight>/``.

    Returns:
        The :class:`AdaptationResult`.
    """
    duration_s = check_positive(duration_s, "duration_s")
    change_time_s = check_nonnegative(change_time_s, "change_time_s")
    mass_change_kg = check_positive(mass_change_kg, "mass_change_kg")
    check_positive(band_m, "band_m")
    check_positive(tight_band_m, "tight_band_m")
    check_nonnegative(hold_s, "hold_s")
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
        agent = _load(checkpoint, "none" if name == "no_projection" else "posterior")
        try:
            out[name] = fly(
                env,
                steps,
                agent=agent,
                learn=name != "frozen",
                seed=seed,
                start_h=start_h,
                logger=lg,
                tag=f"fig4_{name}",
            )
        finally:
            agent.close()

    def per(fn: Callable[[Flight], float]) -> dict[str, float]:
        return {n: (fn(out[n]) if n in out else math.nan) for n in ADAPTATION_FLIGHTS}

    last = duration_s - 20.0
    return AdaptationResult(
        flights=out,
        change_time_s=float(change_time_s),
        mass_change_kg=float(mass_change_kg),
        band_m=float(band_m),
        tight_band_m=float(tight_band_m),
        hold_s=float(hold_s),
        recovery_s=per(lambda f: recovery_time(f.time, f.d, change_time_s, band_m, hold_s)),
        recovery_tight_s=per(
            lambda f: recovery_time(f.time, f.d, change_time_s, tight_band_m, hold_s)
        ),
        iae_ms=per(lambda f: integrated_error(f.time, f.d, change_time_s)),
        max_error_m=per(lambda f: float(np.max(np.abs(f.d[f.time >= change_time_s]), initial=0))),
        offset_m=per(lambda f: float(np.mean(f.d[f.time >= min(last, f.time[-1])]))),
        n_dynamics={n: int(f.n_dynamics[-1]) for n, f in out.items()},
    )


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
