"""The rest of Stable-Baselines3's shape: from_env binds the env (env, get_env, set_env);
learn's signature and defaults, the bound env as learn's default, num_timesteps with
reset_num_timesteps, tb_log_name's runs, the progress bar over the learner's catch-up; predict's
default."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest

from torchgpvi import OnlineValueIteration, QuadraticReward
from torchgpvi.errors import InputValidationError
from torchgpvi.wrappers import CosSinToAngle

TINY = {
    "capacity_dynamics": 30,
    "capacity_value": 30,
    "value_points": 10,
    "hyper_steps": 3,
}


def pendulum(max_steps: int = 200) -> gym.Env:
    return CosSinToAngle(gym.make("Pendulum-v1", max_episode_steps=max_steps))


def reward() -> QuadraticReward:
    return QuadraticReward([1.0, 0.1], periodic=[0])


def test_learn_has_sb3_s_signature_and_defaults():
    params = inspect.signature(OnlineValueIteration.learn).parameters
    names = list(params)[1:7]
    assert names == [
        "total_timesteps",
        "callback",
        "log_interval",
        "tb_log_name",
        "reset_num_timesteps",
        "progress_bar",
    ]
    assert params["callback"].default is None
    assert params["reset_num_timesteps"].default is True
    assert params["progress_bar"].default is False
    assert params["log_interval"].default >= 1 and isinstance(params["tb_log_name"].default, str)
    assert inspect.signature(OnlineValueIteration.predict).parameters["deterministic"].default


def test_from_env_binds_the_env_and_learn_uses_it():
    env = pendulum(max_steps=10)
    agent = OnlineValueIteration.from_env(env, reward(), **TINY)
    assert agent.env is env and agent.get_env() is env
    assert agent.learn(total_timesteps=12) is agent
    assert agent.num_timesteps == 12 == agent.num_steps
    agent.learn(5, reset_num_timesteps=False)
    assert agent.num_timesteps == 17
    agent.learn(4)  # reset_num_timesteps=True (the default) starts the count again
    assert agent.num_timesteps == 4 and agent.num_steps == 21  # what was learned stays


def test_set_env_checks_the_spaces_and_a_rejected_env_changes_nothing():
    env = pendulum(max_steps=10)
    agent = OnlineValueIteration.from_env(env, reward(), **TINY)
    other = pendulum(max_steps=5)
    agent.set_env(other)
    assert agent.get_env() is other
    with pytest.raises(InputValidationError, match="^env"):
        agent.set_env(gym.make("Pendulum-v1"))  # 3 observed coordinates, the agent has 2
    assert agent.get_env() is other
    agent.learn(5)
    assert agent.num_steps == 5


def test_learn_without_a_bound_env_says_how_to_give_one():
    agent = OnlineValueIteration(
        reward(),
        state_dim=2,
        action_low=[-2.0],
        action_high=[2.0],
        periodic=[0],
        state_low=[-3.2, -8.0],
        state_high=[3.2, 8.0],
        **TINY,
    )
    assert agent.get_env() is None
    with pytest.raises(InputValidationError, match="^env: none bound"):
        agent.learn(5)
    agent.learn(5, env=pendulum())
    assert agent.num_steps == 5 and agent.get_env() is None  # env= does not bind


def test_the_earlier_learn_env_n_form_still_works():
    env = pendulum(max_steps=10)
    agent = OnlineValueIteration.from_env(env, reward(), **TINY)
    agent.learn(pendulum(max_steps=10), 6)
    assert agent.num_steps == 6


def test_each_learn_logs_to_a_new_tensorboard_run_named_by_tb_log_name(tmp_path):
    env = pendulum(max_steps=5)
    agent = OnlineValueIteration.from_env(env, reward(), tensorboard_log=tmp_path, **TINY)
    agent.learn(5, tb_log_name="ovi")
    agent.learn(5, tb_log_name="ovi")
    agent.learn(5, tb_log_name="ovi", reset_num_timesteps=False)  # continues the last run
    agent.close()
    runs = sorted(p.name for p in tmp_path.iterdir())
    assert runs == ["ovi_1", "ovi_2"]
    assert all(any((tmp_path / r).glob("events.out.tfevents.*")) for r in runs)


def test_the_progress_bar_covers_the_steps_and_the_learner_s_catch_up(capsys):
    env = pendulum(max_steps=10)
    agent = OnlineValueIteration.from_env(env, reward(), background=True, **TINY)
    try:
        agent.learn(30, progress_bar=True)
        assert agent.learner_caught_up()  # learn returned once the learner had caught up
        assert agent.learner_stats.transitions == 30
    finally:
        agent.close()
    err = capsys.readouterr().err
    assert "30/30" in err


def test_predict_is_greedy_by_default():
    env = pendulum()
    agent = OnlineValueIteration.from_env(env, reward(), epsilon=1.0, **TINY)
    agent.learn(10)
    obs = np.array([[0.5, 0.0], [3.0, 1.0]])
    a1 = agent.predict(obs)[0]
    a2 = agent.predict(obs)[0]
    assert np.array_equal(a1, a2)  # epsilon 1 would draw uniform actions if it explored
    assert not np.array_equal(agent.predict(obs, deterministic=False)[0], a1)


def test_learn_is_reproducible_from_the_agent_s_seed_alone():
    """No ``seed=`` given: the first learn on an env seeds its reset with the agent's seed, as
    SB3 seeds its env with the model's; the second learn continues the env's stream."""
    from torchgpvi.testing import agent_state, assert_same_state

    def run(seed):
        agent = OnlineValueIteration.from_env(pendulum(max_steps=8), reward(), seed=seed, **TINY)
        agent.learn(12)
        agent.learn(6)
        return agent

    a, b, c = run(0), run(0), run(1)
    assert_same_state(agent_state(a), agent_state(b))
    assert not np.array_equal(a.dynamics.inputs.numpy(), c.dynamics.inputs.numpy())


def test_from_env_rounds_follow_the_data_unless_the_rounds_are_set():
    env = pendulum()
    sizes = {k: v for k, v in TINY.items() if k != "hyper_steps"}  # (a round setting)
    derived = OnlineValueIteration.from_env(env, reward(), **sizes).config.training
    assert derived.schedule == "doubling" and derived.due(160) and not derived.due(300)
    every = OnlineValueIteration.from_env(env, reward(), train_every=50, **sizes).config.training
    assert every.schedule == "every" and every.every == 50
    assert not every.due(100 + 1) and every.due(150)
