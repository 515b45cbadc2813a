"""The SB3-shaped agent on a Gymnasium env the project does not ship (Pendulum-v1 through
CosSinToAngle, MountainCarContinuous-v0 through ScaleObservation): from_env's derived settings,
learn's step counting and callback, predict against the agent's own greedy action, save/load."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchgpvi import OnlineValueIteration, QuadraticReward
from torchgpvi.errors import InputValidationError
from torchgpvi.sb3 import NU_FRACTION, VALUE_NOISE_FRACTION, settings_from_spaces
from torchgpvi.wrappers import CosSinToAngle, ScaleObservation

TINY = {
    "capacity_dynamics": 40,
    "capacity_value": 60,
    "train_every": 10,
    "hyper_steps": 5,
    "background": False,  # learning in this process: reproducible
}


def pendulum(max_steps: int = 200) -> gym.Env:
    return CosSinToAngle(gym.make("Pendulum-v1", max_episode_steps=max_steps))


def reward() -> QuadraticReward:
    return QuadraticReward([1.0, 0.1], periodic=[0])


def reward_mc(env: gym.Env) -> QuadraticReward:
    goal = env.get_wrapper_attr("to_state")([0.45, 0.0])  # the goal position, scaled
    return QuadraticReward([1.0, 0.0], target=goal)


def test_from_env_derives_sizes_bounds_and_scales_from_the_spaces():
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), seed=3, value_points=20, background=False)
    c = agent.config
    assert c.state_dim == 2 and c.actions.low == (-2.0,) and c.actions.high == (2.0,)
    assert c.periodic == (0,)  # from the wrapper
    assert c.state_low == pytest.approx((-math.pi, -8.0)) and c.state_high == (math.pi, 8.0)
    # nu: a fixed fraction of every coordinate's box width (the per-coordinate scales)
    assert c.dynamics.nu == NU_FRACTION == c.value.nu
    assert c.dynamics.scales == pytest.approx((2 * math.pi, 16.0, 4.0))
    assert c.value.scales == pytest.approx((2 * math.pi, 16.0))
    assert c.value.preload == 20 and len(agent.value) == 20  # the setting wins
    states = agent.value.inputs.numpy()
    assert (states >= [-math.pi, -8.0]).all() and (states <= [math.pi, 8.0]).all()
    assert agent.state_names == ("theta", "theta_dot") and c.seed == 3


def test_settings_from_spaces_numbers():
    box = gym.spaces.Box(np.array([-1.0, -10.0]), np.array([3.0, 10.0]), dtype=np.float64)
    act = gym.spaces.Box(-5.0, 5.0, (1,), dtype=np.float64)
    r = QuadraticReward([1.0, 0.0])
    s = settings_from_spaces(box, act, r)
    assert s["value_points"] == 200 and s["nu_dynamics"] == 0.032
    assert s["dynamics_scales"] == [4.0, 20.0, 10.0] and s["value_scales"] == [4.0, 20.0]
    # the reward's range over the box is at most 9 (s0 = 3) and at least 0: spread <= 9
    assert 0 < s["value_noise_floor"] <= (VALUE_NOISE_FRACTION * 9.0) ** 2
    # the pendulum preset is the calibration point: nu 0.2; the noise floor is
    # (VALUE_NOISE_FRACTION x the reward's range)^2 where the preset's 30 is (0.12 x the range)^2
    pend = settings_from_spaces(
        gym.spaces.Box(np.array([-math.pi, -6.0]), np.array([math.pi, 6.0]), dtype=np.float64),
        gym.spaces.Box(-5.0, 5.0, (1,), dtype=np.float64),
        QuadraticReward([1.0, 1.0], periodic=[0]),
    )
    assert pend["nu_dynamics"] * pend["dynamics_scales"][0] == pytest.approx(0.2, abs=0.005)
    ratio = (VALUE_NOISE_FRACTION / 0.12) ** 2
    assert ratio * 20 < pend["value_noise_floor"] < ratio * 35
    unbounded = gym.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float64)
    s = settings_from_spaces(unbounded, act, r)
    assert "state_low" not in s and "nu_dynamics" not in s
    with pytest.raises(InputValidationError, match="action_space"):
        settings_from_spaces(box, gym.spaces.Box(-np.inf, np.inf, (1,)), r)
    with pytest.raises(InputValidationError, match="reward"):
        settings_from_spaces(box, act, QuadraticReward([1.0, 1.0, 1.0]))


def test_learn_counts_environment_steps_across_episodes():
    env = pendulum(max_steps=10)
    agent = OnlineValueIteration.from_env(env, reward(), value_points=10, **TINY)
    seen = []
    out = agent.learn(25, callback=lambda info: seen.append((info.num_timesteps, info.episode)))
    assert out is agent and agent.num_steps == 25
    assert [n for n, _ in seen] == list(range(1, 26))
    assert [e for _, e in seen] == [1] * 10 + [2] * 10 + [3] * 5


def test_a_callback_returning_false_stops_learning():
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), value_points=10, **TINY)
    agent.learn(50, callback=lambda info: info.num_timesteps < 7, env=env)
    assert agent.num_steps == 7
    agent.learn(3, callback=lambda info: None, env=env)  # None continues
    assert agent.num_steps == 10


def test_learn_and_predict_reject_bad_input_before_any_step():
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), value_points=10, **TINY)
    for bad in (0, -1, 2.5):
        with pytest.raises(InputValidationError, match="total_timesteps"):
            agent.learn(env, bad)
    with pytest.raises(InputValidationError, match="env"):
        agent.learn(gym.make("Pendulum-v1"), 5)  # 3 observed coordinates, the agent has 2
    with pytest.raises(InputValidationError, match="callback"):
        agent.learn(5, callback=3, env=env)
    for bad in (np.zeros(3), np.zeros((2, 3)), [np.nan, 0.0], np.zeros((1, 1, 2))):
        with pytest.raises(InputValidationError, match="observation"):
            agent.predict(bad)
    assert agent.num_steps == 0


def test_predict_is_the_greedy_grid_argmax_batched():
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), seed=1, value_points=30, **TINY)
    agent.learn(env, 40, seed=0)
    obs = np.random.default_rng(0).uniform([-math.pi, -8.0], [math.pi, 8.0], size=(9, 2))
    actions, state = agent.predict(obs)
    assert state is None and actions.shape == (9, 1) and actions.dtype == np.float64
    # independent of the batch: the agent's own one-state greedy action, state by state
    for o, a in zip(obs, actions):
        np.testing.assert_allclose(a, agent.act(o, explore=False), rtol=0, atol=0)
        single, _ = agent.predict(o)
        assert single.shape == (1,) and single[0] == a[0]
    # a brute-force argmax over the grid for one state
    s = torch.as_tensor(obs[0], dtype=agent.dtype)
    q = torch.stack([agent.q_function(s, a)[0] for a in agent.action_grid])
    assert actions[0, 0] == pytest.approx(float(agent.action_grid[q.argmax(), 0]))


def test_predict_explores_from_the_agents_generator():
    env = pendulum()
    agent = OnlineValueIteration.from_env(
        env, reward(), value_points=10, epsilon=1.0, background=False
    )
    obs = np.zeros((200, 2))
    a1, _ = agent.predict(obs, deterministic=False)
    assert (np.abs(a1) <= 2.0).all() and len(np.unique(a1)) > 150  # uniform, not the grid
    agent.generator.manual_seed(0)
    b1, _ = agent.predict(obs, deterministic=False)
    agent.generator.manual_seed(0)
    b2, _ = agent.predict(obs, deterministic=False)
    np.testing.assert_array_equal(b1, b2)
    greedy, _ = agent.predict(obs, deterministic=True)
    assert len(np.unique(greedy)) == 1


def test_save_and_load_keep_the_policy(tmp_path):
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), value_points=20, **TINY)
    agent.learn(env, 30, seed=0).save(tmp_path / "a.pt")
    loaded = OnlineValueIteration.load(tmp_path / "a.pt", device="cpu")
    obs = np.random.default_rng(1).uniform([-3, -8], [3, 8], size=(16, 2))
    np.testing.assert_array_equal(agent.predict(obs)[0], loaded.predict(obs)[0])
    assert loaded.num_steps == 30


def test_learn_is_deterministic_for_a_seed():
    def once():
        env = pendulum(max_steps=15)
        agent = OnlineValueIteration.from_env(env, reward(), seed=2, value_points=10, **TINY)
        agent.learn(env, 20, seed=4)
        return agent.value.targets.clone()

    torch.testing.assert_close(once(), once(), rtol=0, atol=0)


def test_mountain_car_with_a_scaled_observation_and_a_goal_reward():
    env = ScaleObservation(gym.make("MountainCarContinuous-v0"))
    agent = OnlineValueIteration.from_env(env, reward_mc(env), value_points=10, **TINY)
    assert agent.config.state_low == (-1.0, -1.0) and agent.config.periodic == ()
    small = OnlineValueIteration.from_env(env, reward_mc(env), capacity_value=25, background=False)
    assert small.config.value.preload == 25 == len(small.value)  # the preload fits the budget
    assert agent.config.dynamics.nu == NU_FRACTION
    assert agent.config.dynamics.scales == (2.0, 2.0, 2.0)  # the scaled box and the action's
    agent.learn(env, 12, seed=0)
    a, _ = agent.predict(np.zeros((3, 2)))
    assert a.shape == (3, 1) and (np.abs(a) <= 1.0).all()


def test_from_env_preloads_at_most_the_value_budget():
    """100 d preloaded states would exceed the default GP^v budget (250) for d = 3: the
    preload is capped at the budget, the flat key's or the section's, and not when unbounded."""
    env = gym.make("Pendulum-v1")
    r = QuadraticReward([1.0, 1.0, 0.1])
    kw = {"background": False}
    assert len(OnlineValueIteration.from_env(env, r, **kw).value) == 250
    assert len(OnlineValueIteration.from_env(env, r, capacity_value=120, **kw).value) == 120
    assert len(OnlineValueIteration.from_env(env, r, value={"budget": 90}, **kw).value) == 90
    assert len(OnlineValueIteration.from_env(env, r, capacity_value=None, **kw).value) == 300
