"""Tests of the evaluation runs (paper criterion) and the generic roll-out."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import torchgpvi.envs  # noqa: F401  (registers the ids)
from torchgpvi.envs import Blimp, PaperPendulum, pendulum_step
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import (
    PENDULUM_OPTIMUM,
    EvalResult,
    evaluate_blimp,
    evaluate_pendulum,
    pendulum_evaluator,
)


class CountingPolicy:
    """Constant torque; records resets and calls."""

    def __init__(self, torque: float) -> None:
        self.torque = torque
        self.resets = 0
        self.calls = 0

    def reset(self) -> None:
        self.resets += 1
        self.calls = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.array([self.torque])


def test_pendulum_error_counts_the_start_state() -> None:
    res = evaluate_pendulum(lambda obs: np.zeros(1))
    # With a = 0 from exactly [-pi, 0] the pendulum stays down: phi_t = -pi for all t
    # (sin(-pi) ~ 1e-16 aside), so the error is 50 pi^2.
    assert isinstance(res, EvalResult)
    assert res.error == pytest.approx(50 * math.pi**2, rel=1e-9)
    assert res.states.shape == (50, 2)
    assert res.actions.shape == (50, 1)
    assert res.rewards.shape == (50,)
    np.testing.assert_array_equal(res.states[0], [-math.pi, 0.0])


def test_pendulum_error_matches_a_hand_rollout() -> None:
    policy = CountingPolicy(3.0)
    res = evaluate_pendulum(policy)
    env = PaperPendulum()
    s = np.array([-math.pi, 0.0])
    expected = 0.0
    for _ in range(50):
        expected += s[0] ** 2  # s_0 .. s_49
        s = pendulum_step(s, 3.0, env.params)
    assert res.error == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(res.final_state, s)
    np.testing.assert_allclose(res.rewards, -(res.states**2).sum(axis=1))
    assert policy.resets == 1 and policy.calls == 50


def test_pendulum_evaluation_is_noise_free_and_leaves_env_alone() -> None:
    env = gym.make("torchgpvi/PaperPendulum-v0", friction=0.1)  # noisy, wrapped
    env.reset(seed=0, options={"state": [0.1, 0.2]})
    before = env.unwrapped.state
    a = evaluate_pendulum(CountingPolicy(2.0), env)
    b = evaluate_pendulum(CountingPolicy(2.0), env)
    assert a.error == b.error
    np.testing.assert_array_equal(env.unwrapped.state, before)
    # It used the env's friction, not the default one.
    assert a.error != evaluate_pendulum(CountingPolicy(2.0)).error


def test_result_arrays_are_read_only() -> None:
    res = evaluate_pendulum(lambda obs: np.zeros(1))
    with pytest.raises(ValueError):
        res.states[0, 0] = 1.0


def test_blimp_evaluation_with_a_pd_controller() -> None:
    def pd(obs: np.ndarray) -> np.ndarray:
        d, v = obs
        return np.array([np.clip(0.077 + 1.0 * d - 2.0 * v, -1.0, 1.0)])

    res = evaluate_blimp(pd, steps=160, start_h=0.5)
    assert res.states.shape == (160, 2)
    np.testing.assert_allclose(res.states[0], [1.5, 0.0])
    tail = res.states[-40:, 0]
    assert res.error == pytest.approx(np.mean(np.abs(tail)))
    assert res.error < 0.05


def test_blimp_evaluation_keeps_the_mass_change() -> None:
    def hover(obs: np.ndarray) -> np.ndarray:
        return np.array([0.0766])  # hover thrust of the nominal blimp

    plain = evaluate_blimp(hover, Blimp(), steps=120, start_h=2.0)
    changed = evaluate_blimp(
        hover, Blimp(mass_change=0.01, mass_change_time=20.0), steps=120, start_h=2.0
    )
    np.testing.assert_array_equal(plain.states[:40], changed.states[:40])
    assert changed.error > plain.error + 0.5


def test_wrong_env_types_are_rejected() -> None:
    with pytest.raises(InputValidationError, match="env"):
        evaluate_pendulum(lambda obs: np.zeros(1), Blimp())
    with pytest.raises(InputValidationError, match="env"):
        evaluate_blimp(lambda obs: np.zeros(1), PaperPendulum())
    with pytest.raises(InputValidationError, match="steps"):
        evaluate_pendulum(lambda obs: np.zeros(1), steps=0)


def test_pendulum_evaluator_is_the_greedy_evaluation_run() -> None:
    class Greedy:
        def act(self, state: np.ndarray, explore: bool = True) -> np.ndarray:
            assert not explore
            return np.array([np.clip(-3.0 * state[1], -5.0, 5.0)])

    err, states = pendulum_evaluator(Greedy())
    ref = evaluate_pendulum(lambda s: Greedy().act(s, explore=False))
    assert err == ref.error and states.shape == (50, 2)
    np.testing.assert_array_equal(states, ref.states)
    assert err > PENDULUM_OPTIMUM  # no policy beats the DP optimum
