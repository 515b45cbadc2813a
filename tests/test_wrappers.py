"""The observation adapters against the wrapped env's true state."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from torchgpvi.errors import InputValidationError
from torchgpvi.wrappers import CosSinToAngle, ScaleObservation, env_attr


def test_cos_sin_to_angle_recovers_the_pendulums_angle():
    env = CosSinToAngle(gym.make("Pendulum-v1"))
    obs, _ = env.reset(seed=3)
    for _ in range(30):
        th, thdot = env.unwrapped.state
        assert obs[0] == pytest.approx(math.remainder(th, 2 * math.pi), abs=1e-6)
        assert obs[1] == pytest.approx(thdot, abs=1e-6)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.array([1.5], dtype=np.float32))
    assert env.periodic == (0,) and env.state_names == ("theta", "theta_dot")
    assert env.observation_space.shape == (2,)


def test_cos_sin_to_angle_keeps_the_other_coordinates_in_order():
    class Obs(gym.Env):
        observation_space = gym.spaces.Box(-5.0, 5.0, (4,), dtype=np.float64)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float64)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.array([0.5, math.sin(2.0), 4.0, math.cos(2.0)]), {}

    env = CosSinToAngle(Obs(), cos_index=3, sin_index=1, name="alpha")
    obs, _ = env.reset()
    np.testing.assert_allclose(obs, [2.0, 0.5, 4.0])
    assert env.state_names == ("alpha", "x0", "x2")
    for kw in ({"cos_index": 7}, {"cos_index": 1, "sin_index": 1}):
        with pytest.raises(InputValidationError):
            CosSinToAngle(Obs(), **kw)


def test_scale_observation_maps_the_box_onto_the_unit_box():
    env = ScaleObservation(gym.make("MountainCarContinuous-v0"))
    np.testing.assert_allclose(env.to_state([-1.2, -0.07]), [-1.0, -1.0])
    np.testing.assert_allclose(env.to_state([0.6, 0.07]), [1.0, 1.0])
    np.testing.assert_allclose(env.to_state([0.45, 0.0]), [0.8333333333, 0.0])
    x = np.array([-0.3, 0.01])
    np.testing.assert_allclose(env.from_state(env.to_state(x)), x)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(env.from_state(obs), env.unwrapped.state, atol=1e-6)
    assert env_attr(env, "periodic", ()) == () and env_attr(env, "nope", 5) == 5
    with pytest.raises(InputValidationError, match="bounded"):
        ScaleObservation(gym.make("CartPole-v1"))
