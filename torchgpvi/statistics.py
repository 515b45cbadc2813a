"""The statistics the experiments report: pure functions of arrays, no experiment types.

* Over seeds (learning curves, ``S x E`` = seeds x episodes): :func:`episode_quartiles` (the
  quartile band of Fig. 1) and :func:`from_episode_median` (the pooled median from episode 5
  that the docs quote).
  :func:`run_target_odds` resamples seed-runs to estimate how often a run of ``n`` seeds meets
  a per-episode median target.
* Over a time series of the distance to a goal ``d`` (the blimp, Fig. 3 and Fig. 4):
  :func:`steady_state_error` (mean ``|d|`` over the last ``window`` seconds),
  :func:`settling_time` (from when every later window's mean ``|d|`` stays within ``band``),
  :func:`recovery_time` (seconds after an event until ``|d|`` stays within ``band`` for
  ``hold`` seconds) and :func:`integrated_error` (``sum |d_t| dt``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torchgpvi._validation import check_int, check_nonnegative, check_positive
from torchgpvi.errors import InputValidationError

__all__ = [
    "curve_arrays",
    "curve_figures",
    "episode_quartiles",
    "from_episode_median",
    "integrated_error",
    "recovery_time",
    "run_target_odds",
    "settling_time",
    "steady_state_error",
]


# ------------------------------------------------------------------------------- over seeds
def episode_quartiles(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """25th percentile, median and 75th percentile over seeds (``numpy.percentile``, linear).

    Args:
        values: ``S x E`` (seeds x episodes), finite.

    Returns:
        ``(q25, median, q75)``, each of shape ``E``.

    Raises:
        InputValidationError: naming ``values``.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
        raise InputValidationError(f"values: expected a non-empty S x E array, got {v.shape}")
    if not np.isfinite(v).all():
        raise InputValidationError("values: contains NaN or inf")
    q25, med, q75 = np.percentile(v, [25.0, 50.0, 75.0], axis=0)
    return q25, med, q75


def from_episode_median(errors: np.ndarray, first: int = 5) -> float:
    """Median of all evaluation errors of episodes ``first .. E`` over all seeds.

    Args:
        errors: ``S x E``.
        first: 1-based first episode counted (``<= E``).

    Returns:
        The pooled median (``nan`` never: at least one value is counted).

    Raises:
        InputValidationError: naming ``errors`` or ``first``.
    """
    e = np.asarray(errors, dtype=float)
    if e.ndim != 2 or e.size == 0:
        raise InputValidationError(f"errors: expected a non-empty S x E array, got {e.shape}")
    first = check_int(first, "first", minimum=1)
    if first > e.shape[1]:
        raise InputValidationError(f"first: {first} exceeds the {e.shape[1]} episodes")
    return float(np.median(e[:, first - 1 :]))


# ------------------------------------------------------------------------- time series
def _series(time_s: object, d: object) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(time_s, dtype=np.float64)
    x = np.asarray(d, dtype=np.float64)
    if t.ndim != 1 or t.size < 1:
        raise InputValidationError(f"time_s: expected a non-empty 1-D array, got shape {t.shape}")
    if x.shape != t.shape:
        raise InputValidationError(f"d: expected shape {t.shape} like time_s, got {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise InputValidationError("time_s/d: must be finite")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise InputValidationError("time_s: must be strictly increasing")
    return t, x


def steady_state_error(time_s: object, d: object, window: float = 60.0) -> float:
    """Mean ``|d|`` (m) over the samples with ``time_s > time_s[-1] - window``.

    Args:
        time_s: ``T`` increasing sample times (s).
        d: ``T`` distances to the goal (m).
        window: length (s) of the final stretch averaged.
    """
    t, x = _series(time_s, d)
    window = check_positive(window, "window")
    return float(np.mean(np.abs(x[t > t[-1] - window])))


def settling_time(time_s: object, d: object, band: float = 0.1, window: float = 20.0) -> float:
    """First sample time from which every window of ``window`` s has mean ``|d|`` <= ``band``.

    The windows start at each sample ``t_k`` and hold the samples in ``[t_k, t_k + window)``;
    only windows that end within the record count. Returns ``nan`` if the last complete window
    is outside the band (or the record is shorter than one window).

    Args:
        time_s: ``T`` increasing sample times (s), evenly spaced.
        d: ``T`` distances to the goal (m).
        band: tolerance (m) of the windowed mean ``|d|``.
        window: averaging window (s).
    """
    t, x = _series(time_s, d)
    band = check_positive(band, "band")
    window = check_positive(window, "window")
    dt = float(t[1] - t[0]) if t.size > 1 else window
    n = int(round(window / dt))
    if n < 1 or n > t.size:
        return math.nan
    c = np.concatenate([[0.0], np.cumsum(np.abs(x))])
    means = (c[n:] - c[:-n]) / n  # windows starting at samples 0 .. T-n
    bad = np.flatnonzero(means > band)
    if bad.size == 0:
        return float(t[0])
    k = int(bad[-1]) + 1
    return float(t[k]) if k < means.size else math.nan


def recovery_time(
    time_s: object, d: object, after: float, band: float = 0.1, hold: float = 10.0
) -> float:
    """Seconds after ``after`` until ``|d|`` stays within ``band`` for at least ``hold`` s.

    The answer is ``t - after`` for the first sample time ``t >= after`` such that every sample
    in ``[t, t + hold]`` has ``|d| <= band`` and ``t + hold <= time_s[-1]``; 0 if the blimp
    never leaves the band; ``nan`` if no such ``t`` exists in the record.

    Args:
        time_s: ``T`` increasing sample times (s).
        d: ``T`` distances to the goal (m).
        after: the event (s), e.g. the mass change.
        band: tolerance (m).
        hold: how long (s) ``|d|`` must stay within ``band``.
    """
    t, x = _series(time_s, d)
    after = check_nonnegative(after, "after")
    band = check_positive(band, "band")
    hold = check_nonnegative(hold, "hold")
    inside = np.abs(x) <= band
    eps = 1e-9 * max(1.0, abs(float(t[-1])))
    for k in np.flatnonzero((t >= after - eps) & inside):
        end = t[k] + hold
        if end > t[-1] + eps:
            break
        seg = (t >= t[k] - eps) & (t <= end + eps)
        if inside[seg].all():
            return max(0.0, float(t[k]) - after)
    return math.nan


def integrated_error(time_s: object, d: object, start: float = 0.0, end: float = math.inf) -> float:
    """``sum |d_k| dt_k`` (m s) over the samples with ``start <= time_s < end`` (rectangle rule,
    ``dt_k`` the spacing to the next sample; the last sample gets the previous spacing)."""
    t, x = _series(time_s, d)
    if t.size < 2:
        raise InputValidationError("time_s: need at least 2 samples")
    dt = np.diff(t, append=2 * t[-1] - t[-2])
    sel = (t >= start) & (t < end)
    return float(np.sum(np.abs(x[sel]) * dt[sel]))


def curve_figures(ratios: np.ndarray, total_steps: np.ndarray) -> dict[str, object]:
    """The learning figures of a learning curve (``benchmarks/learning_curve.py``,
    ``benchmarks/compare_curves.py``).

    Args:
        ratios: ``S x E`` evaluation errors over the optimum (seeds x episodes).
        total_steps: ``E`` transitions observed by the end of each episode.

    Returns:
        ``median`` (``E``, per episode), ``within_110_from_3`` (the fraction of seed-episodes
        within 1.10x over episodes 3 to ``E``; ``None`` for fewer than 3 episodes),
        ``median_within_110_from`` (the first episode from which the median stays within
        1.10x), ``transitions_to_105`` and ``episode_to_105`` (when the median is first within
        1.05x); ``None`` where not reached.
    """
    med = np.median(ratios, axis=0)
    e = ratios.shape[1]
    stays = next((k + 1 for k in range(e) if (med[k:] <= 1.10).all()), None)
    first = next((k for k in range(e) if med[k] <= 1.05), None)
    return {
        "median": med,
        "within_110_from_3": float((ratios[:, 2:] <= 1.10).mean()) if e >= 3 else None,
        "median_within_110_from": stays,
        "transitions_to_105": int(total_steps[first]) if first is not None else None,
        "episode_to_105": first + 1 if first is not None else None,
    }


def run_target_odds(
    ratios: np.ndarray,
    seeds: int = 10,
    first: int = 5,
    bound: float = 1.10,
    draws: int = 10_000,
    seed: int = 0,
) -> dict[str, object]:
    """How often a run of ``seeds`` seed-runs would have its median within ``bound`` in every
    episode from ``first``: a bootstrap over the seed-runs (rows) of ``ratios``.

    Each draw takes ``seeds`` rows with replacement (the seed-runs are treated as independent
    draws of one agent, so rows of repeated runs of the same seeds count separately) and
    counts the episodes ``first .. E`` whose median over the drawn rows is within ``bound``.

    Args:
        ratios: ``S x E`` evaluation errors over the optimum (seed-runs x episodes), finite.
        seeds: seed-runs per simulated run (>= 1).
        first: the first episode of the target (1-based, ``<= E``).
        bound: the median's bound (> 0).
        draws: bootstrap draws (>= 1).
        seed: seeds ``numpy.random.default_rng``.

    Returns:
        ``meets`` (the fraction of draws within ``bound`` in every episode), ``episodes``
        (``E - first + 1``), ``mean_within`` (the mean count of such episodes), ``within_q05`` /
        ``within_q50`` / ``within_q95`` (that count's quantiles), ``seed_runs`` (``S``).

    Raises:
        InputValidationError: naming the bad argument.
    """
    r = np.asarray(ratios, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] < 1 or not np.isfinite(r).all():
        raise InputValidationError(f"ratios: expected a finite S x E array, got shape {r.shape}")
    check_int(seeds, "seeds", minimum=1)
    check_int(first, "first", minimum=1)
    if first > r.shape[1]:
        raise InputValidationError(f"first: {first} is past the last episode ({r.shape[1]})")
    check_positive(bound, "bound")
    check_int(draws, "draws", minimum=1)
    check_int(seed, "seed", minimum=0)
    idx = np.random.default_rng(seed).integers(0, r.shape[0], size=(draws, seeds))
    med = np.median(r[idx][:, :, first - 1 :], axis=1)  # draws x episodes
    within = (med <= bound).sum(axis=1)
    n = r.shape[1] - first + 1
    q05, q50, q95 = np.quantile(within, [0.05, 0.5, 0.95])
    return {
        "meets": float((within == n).mean()),
        "episodes": n,
        "mean_within": float(within.mean()),
        "within_q05": float(q05),
        "within_q50": float(q50),
        "within_q95": float(q95),
        "seed_runs": int(r.shape[0]),
    }


def curve_arrays(task_results: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """One task's results (``{"seeds": {seed: run_curve(...)}}``) as arrays.

    Returns:
        ``(steps E, returns S x E, seeds S)``; every seed must have the same evaluation steps.

    Raises:
        InputValidationError: naming ``task_results`` if the seeds' steps differ or none exist.
    """
    runs = task_results.get("seeds", {})
    if not runs:
        raise InputValidationError("task_results: no seeds")
    seeds = sorted(int(s) for s in runs)
    steps = runs[str(seeds[0])]["steps"]
    for s in seeds:
        if runs[str(s)]["steps"] != steps:
            raise InputValidationError(f"task_results: seed {s} was evaluated at other steps")
    returns = np.array([runs[str(s)]["returns"] for s in seeds], dtype=np.float64)
    return np.asarray(steps), returns, seeds
