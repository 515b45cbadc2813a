"""Soak: a long online run with capped support sets (benchmarks/soak.py) stays healthy."""

from __future__ import annotations

import math

import pytest

from benchmarks.soak import soak


def _healthy(s: dict[str, object]) -> None:
    assert s["exceptions"] == 0, s["first_exception"]
    assert s["non_finite_actions"] == 0
    assert s["targets_finite"]
    assert s["trainer_errors"] == 0 and s["learner_errors"] == 0
    assert s["hyperparameter_rounds"] > 0  # the background trainer did publish


def test_short_soak_with_evictions_and_the_background_learner():
    out = soak(300, window=100, hz=None, capacity_dynamics=40, capacity_value=30, progress=False)
    s = out["summary"]
    _healthy(s)
    # once the learner has caught up, both sets are at their budgets (evicting since)
    assert s["n_dynamics_final"] == 40 and s["n_value_final"] == 30
    assert s["transitions_dropped"] == 0


def test_short_soak_on_the_wall_clock_reports_latencies_per_window():
    out = soak(60, window=30, hz=40.0, capacity_dynamics=20, capacity_value=30, progress=False)
    s = out["summary"]
    assert s["exceptions"] == 0 and s["non_finite_actions"] == 0 and s["targets_finite"]
    assert s["trainer_errors"] == 0
    assert [w["end_step"] for w in out["windows"]] == [30, 60]
    for w in out["windows"]:  # measured on every step of the window (nan if none was)
        assert math.isfinite(w["act_ms_p99"]) and w["act_ms_p99"] > 0
        assert math.isfinite(w["adopt_ms_p99"]) and w["adopt_ms_p99"] >= 0
        assert 0 <= w["missed"] <= 30 and isinstance(w["missed"], int)
    # the windows split the run: their missed deadlines are the run's, none counted twice
    assert s["missed_deadlines"] == sum(w["missed"] for w in out["windows"])
    assert s["hz"] == 40.0 and s["learner_errors"] == 0


@pytest.mark.slow
def test_soak_20000_steps_memory_flat():
    out = soak(20000, progress=False)
    s = out["summary"]
    _healthy(s)
    # memory flat once the sets are full: allow allocator noise, not growth with the steps
    assert s["rss_growth_after_warmup_mb"] < 100, s
    print(s)
