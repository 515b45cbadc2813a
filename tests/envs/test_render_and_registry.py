"""Registration on ``import torchgpvi`` (with ``max_episode_steps``), ``render_mode="rgb_array"``
frames, and the coordinate names the envs expose."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torchgpvi  # noqa: F401  (registers the ids)
from torchgpvi.envs import ENV_IDS, Blimp, PaperPendulum
from torchgpvi.envs.render import pendulum_frame

ROOT = Path(__file__).resolve().parents[2]


def test_import_torchgpvi_registers_the_ids_in_a_fresh_interpreter():
    code = (
        "import gymnasium as gym, torchgpvi, sys\n"
        "e = gym.make('torchgpvi/PaperPendulum-v0')\n"
        "print(e.spec.max_episode_steps, 'matplotlib' in sys.modules)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["50", "False"]  # and no matplotlib at import


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_specs_carry_the_episode_length(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == ENV_IDS[env_id][2] == env.unwrapped.max_steps
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps, done = steps + 1, terminated or truncated
    assert steps == env.spec.max_episode_steps


@pytest.mark.parametrize("cls", [PaperPendulum, Blimp])
def test_rgb_array_frames(cls):
    env = cls(render_mode="rgb_array")
    check_env(env)  # with the render check
    env.reset(seed=1)
    a = env.render()
    assert a.shape == (200, 200, 3) and a.dtype == np.uint8
    for _ in range(5):
        env.step(np.array([1.0]))
    b = env.render()
    assert not np.array_equal(a, b)  # the picture follows the state
    assert cls().render() is None  # no render mode: nothing drawn


def test_pendulum_frame_draws_the_rod_where_the_angle_says():
    red = (200, 60, 40)

    def rod_pixels(phi):
        img = pendulum_frame(phi)
        ys, xs = np.nonzero((img == red).all(-1))
        return xs.mean() - 100, ys.mean() - 100  # from the pivot (image y grows down)

    x, y = rod_pixels(0.0)  # upright: above the pivot
    assert abs(x) < 2 and y < -20
    x, y = rod_pixels(-math.pi)  # hanging: below
    assert abs(x) < 2 and y > 20
    x, y = rod_pixels(math.pi / 2)  # counter-clockwise from upright: to the left
    assert x < -20 and abs(y) < 2


def test_coordinate_names_and_angles():
    assert PaperPendulum.state_names == ("phi", "phi_dot") and PaperPendulum.periodic == (0,)
    assert PaperPendulum.action_names == ("torque",)
    assert Blimp.state_names == ("d", "v") and Blimp.periodic == ()
    env = gym.make("torchgpvi/PaperPendulum-v0")
    assert env.get_wrapper_attr("state_names") == ("phi", "phi_dot")
