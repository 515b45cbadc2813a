"""torchgpvi.statistics.run_target_odds against binomial closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchgpvi.errors import InputValidationError
from torchgpvi.statistics import run_target_odds


def binomial_at_least(k: int, n: int, q: float) -> float:
    return sum(math.comb(n, j) * q**j * (1 - q) ** (n - j) for j in range(k, n + 1))


@pytest.mark.parametrize(("seeds", "needed"), [(10, 6), (5, 3)])
def test_one_episode_matches_the_binomial_closed_form(seeds, needed):
    # 7 of 10 seed-runs at 1.0, 3 at 2.0: the median of the drawn runs is within 1.10 iff the
    # middle one(s) are 1.0, i.e. at least `needed` draws of 1.0 (for 10: the 5th and 6th)
    r = np.array([[1.0]] * 7 + [[2.0]] * 3)
    draws = 200_000
    out = run_target_odds(r, seeds=seeds, first=1, draws=draws, seed=3)
    p = binomial_at_least(needed, seeds, 0.7)
    assert abs(out["meets"] - p) < 5 * math.sqrt(p * (1 - p) / draws)
    assert out["episodes"] == 1 and out["seed_runs"] == 10


def test_independent_episodes_multiply_and_the_count_has_the_binomial_mean():
    # two episodes; a seed-run is bad in at most one of them, so the events differ per episode
    r = np.array([[1.0, 1.0]] * 6 + [[2.0, 1.0]] * 2 + [[1.0, 2.0]] * 2)
    out = run_target_odds(r, seeds=1, first=1, draws=100_000, seed=1)
    assert out["meets"] == pytest.approx(0.6, abs=0.01)  # one draw: both within iff a good row
    assert out["mean_within"] == pytest.approx(2 * 0.8, abs=0.01)


def test_first_skips_the_early_episodes_and_sure_cases_are_exact():
    r = np.array([[3.0, 1.05, 1.02]] * 4)
    assert run_target_odds(r, seeds=10, first=2, draws=50)["meets"] == 1.0
    assert run_target_odds(r, seeds=10, first=1, draws=50)["meets"] == 0.0
    out = run_target_odds(r, seeds=10, first=2, draws=50)
    assert out["within_q05"] == out["within_q95"] == 2.0


def test_the_same_seed_gives_the_same_odds():
    r = np.random.default_rng(0).uniform(1.0, 1.2, size=(20, 16))
    assert run_target_odds(r, seed=5) == run_target_odds(r, seed=5)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"ratios": np.ones(3)}, "ratios"),
        ({"ratios": np.array([[1.0, np.nan]])}, "ratios"),
        ({"seeds": 0}, "seeds"),
        ({"first": 3}, "first"),
        ({"bound": 0.0}, "bound"),
        ({"draws": 0}, "draws"),
    ],
)
def test_bad_arguments_are_named(kwargs, name):
    args = {"ratios": np.ones((2, 2)), "first": 1} | kwargs
    with pytest.raises(InputValidationError, match=name):
        run_target_odds(**args)
