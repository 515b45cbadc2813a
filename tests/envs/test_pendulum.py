"""Tests of the paper's pendulum environment (eqs. 10-11)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import torchgpvi.envs
from torchgpvi.envs import PaperPendulum, PendulumParams, pendulum_step
from torchgpvi.envs.pendulum import wrap_angle_np
from torchgpvi.errors import InputValidationError


def _hand_step(phi: float, phid: float, a: float, *, l=1.0, m=1.0, mu=0.05, g=9.81, dt=0.1):
    phidd = (-mu * phid + m * g * l * math.sin(phi) + a) / (m * l * l)  # eq. 10
    phi_n = phi + dt * phid + dt * dt / 2 * phidd  # eq. 11
    phid_n = phid + dt * phidd
    return (phi_n + math.pi) % (2 * math.pi) - math.pi, phid_n


def test_check_env_passes_without_warnings() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(PaperPendulum(), skip_render_check=True)
    # The one expected message: the action space is the paper's torque range [-5, 5] N m on
    # purpose, not the normalised [-1, 1] that the checker recommends.
    messages = [str(w.message) for w in caught]
    unexpected = [m for m in messages if "symmetric and normalized space" not in m]
    assert unexpected == []
    assert len(messages) <= 1


def test_registered_and_kwargs_pass_through() -> None:
    env = gym.make("torchgpvi/PaperPendulum-v0", noise_std=0.0, max_torque=3.0)
    assert isinstance(env.unwrapped, PaperPendulum)
    assert env.unwrapped.noise_std == 0.0
    assert env.action_space.high[0] == 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        torchgpvi.envs._register_all()  # a second registration is a silent no-op


def test_spaces_and_start_state() -> None:
    env = PaperPendulum()
    assert env.action_space == gym.spaces.Box(-5.0, 5.0, (1,), np.float64)
    assert env.observation_space.dtype == np.float64
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs, [-math.pi, 0.0])  # exact, no noise on the start
    assert info == {}
    # The invariant velocity bound (m g l + a_max) / mu.
    assert env.params.speed_bound == pytest.approx((9.81 + 5.0) / 0.05)


@pytest.mark.parametrize(
    ("state", "action", "kwargs"),
    [
        ((0.3, -0.5), 2.0, {}),
        ((-math.pi, 0.0), 5.0, {}),
        ((2.9, 3.0), -4.0, {}),  # wraps past +pi
        ((1.0, 0.7), 1.5, {"length": 0.5, "mass": 2.0, "friction": 0.2, "dt": 0.05}),
    ],
)
def test_one_step_matches_eq_11(state, action, kwargs) -> None:
    env = PaperPendulum(noise_std=0.0, **kwargs)
    env.reset(options={"state": state})
    hand = {"l": "length", "m": "mass", "mu": "friction", "dt": "dt"}
    hand_kwargs = {k: kwargs[v] for k, v in hand.items() if v in kwargs}
    expected = _hand_step(*state, action, **hand_kwargs)
    obs, reward, terminated, truncated, info = env.step(np.array([action]))
    np.testing.assert_allclose(obs, expected, rtol=0, atol=1e-12)
    assert reward == pytest.approx(-(state[0] ** 2 + state[1] ** 2))  # r(s_t), before the step
    assert not terminated and not truncated
    assert info["torque"] == action


def test_hand_number_for_one_step() -> None:
    # phi_dd = (0.025 + 9.81 sin 0.3 + 2) / 1 = 4.924053227 rad/s^2, written out once.
    phidd = 0.025 + 9.81 * math.sin(0.3) + 2.0
    expected = np.array([0.3 - 0.05 + 0.005 * phidd, -0.5 + 0.1 * phidd])
    out = pendulum_step(np.array([0.3, -0.5]), 2.0, PendulumParams())
    np.testing.assert_allclose(out, expected, atol=1e-14)
    np.testing.assert_allclose(out, [0.274620266, -0.007594677], atol=1e-9)


def test_actions_outside_the_box_are_clipped() -> None:
    a, b = PaperPendulum(noise_std=0.0), PaperPendulum(noise_std=0.0)
    a.reset()
    b.reset()
    obs_a, *_, info_a = a.step(np.array([50.0]))
    obs_b, *_ = b.step(np.array([5.0]))
    np.testing.assert_array_equal(obs_a, obs_b)
    assert info_a["torque"] == 5.0


def test_episode_is_truncated_at_50_steps() -> None:
    env = PaperPendulum()
    env.reset(seed=0)
    flags = [env.step(np.zeros(1))[2:4] for _ in range(50)]
    assert all(not term for term, _ in flags)
    assert [trunc for _, trunc in flags] == [False] * 49 + [True]


def test_same_seed_gives_identical_trajectories() -> None:
    actions = np.random.default_rng(0).uniform(-5, 5, size=(50, 1))

    def run(seed: int) -> np.ndarray:
        env = PaperPendulum()
        obs = [env.reset(seed=seed)[0]]
        obs += [env.step(a)[0] for a in actions]
        return np.stack(obs)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_noise_has_the_configured_std() -> None:
    env = PaperPendulum(noise_std=0.01)
    clean = pendulum_step(np.array([0.5, 1.0]), 1.0, env.params)
    env.reset(seed=1)
    devs = []
    for _ in range(2000):
        env.reset(options={"state": [0.5, 1.0]})
        devs.append(env.step(np.array([1.0]))[0] - clean)
    std = np.std(np.stack(devs), axis=0)
    np.testing.assert_allclose(std, [0.01, 0.01], rtol=0.1)
    assert np.all(np.abs(np.mean(devs, axis=0)) < 0.002)


def test_noise_free_env_equals_model_function() -> None:
    env = PaperPendulum(noise_std=0.0)
    s, _ = env.reset()
    rng = np.random.default_rng(2)
    for _ in range(50):
        a = rng.uniform(-6, 6, size=1)
        nxt = env.step(a)[0]
        np.testing.assert_array_equal(nxt, pendulum_step(s, a[0], env.params))
        assert env.observation_space.contains(nxt)
        s = nxt


def test_pendulum_step_is_vectorised_and_torch_friendly() -> None:
    rng = np.random.default_rng(3)
    states = np.stack([rng.uniform(-4, 4, (5, 7)), rng.uniform(-8, 8, (5, 7))], axis=-1)
    actions = rng.uniform(-7, 7, (5, 7))
    p = PendulumParams()
    out = pendulum_step(states, actions, p)
    assert out.shape == (5, 7, 2)
    for i in range(5):
        for j in range(7):
            np.testing.assert_allclose(out[i, j], pendulum_step(states[i, j], actions[i, j], p))
    assert np.all(out[..., 0] >= -math.pi) and np.all(out[..., 0] < math.pi)
    st = torch.tensor(states, requires_grad=True)
    out_t = pendulum_step(st, torch.tensor(actions), p)
    np.testing.assert_allclose(out_t.detach().numpy(), out, atol=1e-12)
    out_t.sum().backward()
    assert st.grad is not None and torch.isfinite(st.grad).all()
    # Broadcasting of one state against many actions.
    assert pendulum_step(np.zeros(2), np.linspace(-5, 5, 11), p).shape == (11, 2)


def test_reset_to_arbitrary_state_wraps_angle() -> None:
    env = PaperPendulum()
    obs, _ = env.reset(options={"state": [3 * math.pi / 2, 1.0]})
    np.testing.assert_allclose(obs, [-math.pi / 2, 1.0])
    assert wrap_angle_np(np.array(math.pi)) == pytest.approx(-math.pi)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"mass": 0.0}, "mass"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"max_steps": 0}, "max_steps"),
        ({"friction": 0.0}, "max_speed"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_invalid_arguments_are_named(kwargs, name) -> None:
    with pytest.raises(InputValidationError, match=name):
        PaperPendulum(**kwargs)


def test_invalid_reset_and_step_inputs() -> None:
    env = PaperPendulum()
    with pytest.raises(InputValidationError, match="state"):
        env.reset(options={"state": [1.0]})
    with pytest.raises(InputValidationError, match="options"):
        env.reset(options={"start": [1.0, 0.0]})
    env.reset()
    with pytest.raises(InputValidationError, match="action"):
        env.step(np.array([np.nan]))
