"""Tests of the simulated blimp (vertical motion, RK4, inelastic floor and ceiling)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import torchgpvi.envs  # noqa: F401  (registers the ids)
from torchgpvi.envs import ACTION_GRID, Blimp, BlimpParams, blimp_step
from torchgpvi.errors import InputValidationError

QUIET = {"process_noise_std": 0.0, "sensor_noise_d": 0.0, "sensor_noise_v": 0.0}


@pytest.mark.parametrize("env_id", ["torchgpvi/BlimpAltitude-v0", "torchgpvi/BlimpMassChange-v0"])
def test_check_env_passes_without_warnings(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


def test_registered_defaults() -> None:
    plain = gym.make("torchgpvi/BlimpAltitude-v0").unwrapped
    changed = gym.make("torchgpvi/BlimpMassChange-v0").unwrapped
    assert isinstance(plain, Blimp) and plain.mass_change is None
    assert changed.mass_change == pytest.approx(0.010)
    assert changed.mass_change_time == pytest.approx(40.0)
    assert ACTION_GRID.shape == (41,)
    np.testing.assert_allclose(np.diff(ACTION_GRID), 0.05)


def test_start_is_at_rest_between_0_2_and_1_m() -> None:
    env = Blimp()
    heights = []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        h, v = info["true_state"]
        heights.append(h)
        assert v == 0.0
        assert obs[0] == pytest.approx(2.0 - h, abs=0.06)  # d = h* - h, plus sensor noise
    assert 0.2 <= min(heights) and max(heights) <= 1.0
    assert max(heights) - min(heights) > 0.5


def test_same_seed_gives_identical_trajectories() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 1))

    def run(seed: int) -> np.ndarray:
        env = Blimp()
        obs = [env.reset(seed=seed)[0]]
        obs += [env.step(a)[0] for a in actions]
        return np.stack(obs)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_reward_is_minus_d_squared_before_the_step() -> None:
    env = Blimp(**QUIET)
    env.reset(options={"state": [0.7, 0.1]})
    _, reward, terminated, truncated, info = env.step(np.array([0.3]))
    assert reward == pytest.approx(-0.49)
    assert not terminated and not truncated
    assert info["time"] == pytest.approx(0.5)


def test_episode_length() -> None:
    env = Blimp(max_steps=6)
    env.reset(seed=0)
    truncs = [env.step(np.zeros(1))[3] for _ in range(6)]
    assert truncs == [False] * 5 + [True]


def test_sinks_at_the_closed_form_terminal_velocity() -> None:
    # A tall hall so that the blimp can reach steady state before the floor.
    env = Blimp(ceiling=30.0, **QUIET)
    env.reset(options={"h": 30.0})
    for _ in range(120):  # 60 s, ~8 time constants (M / (2 c_d |v| + b) = 7.4 s)
        obs, *_, info = env.step(np.zeros(1))
    p = env.params
    net = (p.air_density * p.volume - p.mass) * p.gravity  # -0.0230 N: about 2.3 g heavy
    assert net < 0
    # (rho V - m) g = c_d v |v| + b v with v < 0  =>  c_d v^2 - b v + net = 0.
    v_closed = (p.damping - math.sqrt(p.damping**2 - 4 * p.drag_coeff * net)) / (2 * p.drag_coeff)
    assert v_closed == pytest.approx(-0.1759, abs=1e-4)
    assert obs[1] == pytest.approx(v_closed, rel=0.01)
    assert info["true_state"][1] == pytest.approx(v_closed, rel=0.01)
    assert p.terminal_velocity(0.0) == pytest.approx(v_closed, rel=1e-12)
    assert info["true_state"][0] < 30.0 - 7.0  # it has been sinking


def test_floor_and_ceiling_are_inelastic() -> None:
    env = Blimp(**QUIET)
    env.reset(options={"h": 0.3})
    for _ in range(20):
        *_, info = env.step(np.array([-1.0]))
    np.testing.assert_array_equal(info["true_state"], [0.0, 0.0])
    env.reset(options={"h": 4.5})
    for _ in range(20):
        obs, *_, info = env.step(np.array([1.0]))
    np.testing.assert_array_equal(info["true_state"], [5.0, 0.0])
    np.testing.assert_allclose(obs, [-3.0, 0.0])
    assert env.observation_space.contains(obs)
    # Leaving the floor works again once the thrust beats the weight.
    env.reset(options={"h": 0.0})
    *_, info = env.step(np.array([1.0]))
    assert info["true_state"][0] > 0.0 and info["true_state"][1] > 0.0


def test_rk4_substeps_are_converged() -> None:
    p = BlimpParams()
    fine = BlimpParams(substep=0.001)
    rng = np.random.default_rng(1)
    s = np.stack([rng.uniform(-1.5, 1.0, 50), rng.uniform(-0.7, 0.7, 50)], axis=-1)
    a = rng.uniform(-1, 1, 50)
    np.testing.assert_allclose(blimp_step(s, a, p), blimp_step(s, a, fine), atol=1e-9)


def test_blimp_step_is_vectorised_and_torch_friendly() -> None:
    p = BlimpParams()
    rng = np.random.default_rng(2)
    s = np.stack([rng.uniform(-3, 2, (4, 3)), rng.uniform(-1, 1, (4, 3))], axis=-1)
    a = rng.uniform(-1.5, 1.5, (4, 3))
    out = blimp_step(s, a, p, extra_mass=0.01)
    assert out.shape == (4, 3, 2)
    np.testing.assert_allclose(out[2, 1], blimp_step(s[2, 1], a[2, 1], p, extra_mass=0.01))
    out_t = blimp_step(torch.tensor(s), torch.tensor(a), p, extra_mass=0.01)
    np.testing.assert_allclose(out_t.numpy(), out, atol=1e-12)
    assert blimp_step(np.zeros(2), ACTION_GRID, p).shape == (41, 2)


def test_noise_free_env_equals_model_function() -> None:
    env = Blimp(**QUIET)
    obs, _ = env.reset(seed=0)
    for a in np.linspace(-1, 1, 9):
        nxt = env.step(np.array([a]))[0]
        np.testing.assert_array_equal(nxt, blimp_step(obs, a, env.params))
        obs = nxt


def test_mass_change_at_40_s() -> None:
    base = Blimp(**QUIET)
    changed = Blimp(mass_change=0.010, mass_change_time=40.0, **QUIET)
    base.reset(options={"h": 2.0})
    changed.reset(options={"h": 2.0})
    for k in range(100):
        a = np.array([0.077])  # about hover thrust of the nominal blimp
        ob, *_, ib = base.step(a)
        oc, *_, ic = changed.step(a)
        if k < 80:  # steps starting before t = 40 s
            assert ic["extra_mass"] == 0.0
            np.testing.assert_array_equal(ob, oc)
        else:
            assert ic["extra_mass"] == pytest.approx(0.010)
    assert ic["true_state"][0] < ib["true_state"][0] - 1.0  # now 12 g heavy: it sank


def test_sensor_noise_is_on_the_observation_only() -> None:
    env = Blimp(process_noise_std=0.0, sensor_noise_d=0.01, sensor_noise_v=0.005)
    errs = []
    for seed in range(400):
        obs, info = env.reset(seed=seed, options={"state": [0.5, 0.2]})
        errs.append(obs - np.array([2.0 - info["true_state"][0], info["true_state"][1]]))
    np.testing.assert_allclose(np.std(errs, axis=0), [0.01, 0.005], rtol=0.15)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"mass": -1.0}, "mass"),
        ({"substep": 0.03}, "substep"),
        ({"goal_altitude": 6.0}, "goal_altitude"),
        ({"sensor_noise_d": -0.1}, "sensor_noise_d"),
        ({"start_h_low": 0.8, "start_h_high": 0.5}, "start_h_high"),
    ],
)
def test_invalid_arguments_are_named(kwargs, name) -> None:
    with pytest.raises(InputValidationError, match=name):
        Blimp(**kwargs)


def test_invalid_reset_options() -> None:
    env = Blimp()
    with pytest.raises(InputValidationError, match="not both"):
        env.reset(options={"h": 1.0, "state": [1.0, 0.0]})
    with pytest.raises(InputValidationError, match="options"):
        env.reset(options={"height": 1.0})
