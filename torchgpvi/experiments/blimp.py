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

This module runs the experiments. The results, their measures and the Fig. 4 defaults live in
:mod:`torchgpvi.experiments.blimp_results`, the CSV columns and the Fig. 4 table in
:mod:`torchgpvi.experiments.blimp_report`; both are re-exported here, so that
``torchgpvi.experiments.blimp`` stays the one import of the experiment.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from torchgpvi._validation import check_int, check_nonnegative, check_positive
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.baselines.dp import DPPolicy, solve_dp
from torchgpvi.envs.blimp import Blimp, BlimpParams
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import evaluate_blimp
from torchgpvi.experiments.blimp_flight import Flight, fly
from torchgpvi.experiments.blimp_report import (
    adaptation_table,
    fig3_columns,
    fig4_columns,
    write_csv,
)
from torchgpvi.experiments.blimp_results import (
    ADAPTATION_DURATION_S,
    ADAPTATION_FLIGHTS,
    CHANGE_TIME_S,
    FAIL_THRESHOLD_M,
    MASS_CHANGE_KG,
    STEADY_WINDOW_S,
    AdaptationResult,
    OnlineLearningResult,
    adaptation_measures,
    recovery_key,
)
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


_FLIGHT_SETTINGS: dict[str, tuple[dict[str, Any], bool]] = {
    "projection": ({"projection": "posterior"}, True),
    "no_projection": ({"projection": "none"}, True),
    "frozen": ({"projection": "posterior"}, False),
    "fixed_hyperparameters": ({"projection": "posterior", "train_every": 10**9}, True),
}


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
