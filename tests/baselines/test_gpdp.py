"""The GPDP baseline: offline models from random resets, value iteration with the agent's backup."""

from __future__ import annotations

import numpy as np
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.baselines import solve_gpdp
from torchgpvi.envs import PaperPendulum, pendulum_step
from torchgpvi.rewards import QuadraticReward


def make(points):
    return OnlineValueIteration(
        2,
        [-5.0],
        [5.0],
        QuadraticReward([1.0, 1.0], periodic=[0]),
        periodic=[0],
        value_points=points,
        nu_dynamics=0.0,
        nu_value=1e9,
        hyper_steps=20,
    )


def test_gpdp_fits_the_true_dynamics_and_iterates_on_the_sampled_states():
    env = PaperPendulum()
    res = solve_gpdp(
        env,
        make,
        state_low=[-np.pi, -6.0],
        state_high=[np.pi, 6.0],
        n_states=120,
        seed=0,
        max_sweeps=5,
        train_every=5,
        dynamics_steps=60,
    )
    agent = res.agent
    assert len(agent.value) == 120 and len(agent.dynamics) == 120 and res.sweeps == 5
    # GP^d against the noise-free true model at fresh random (s, a)
    g = np.random.default_rng(1)
    s = np.stack([g.uniform(-2.5, 2.5, 200), g.uniform(-4, 4, 200)], -1)
    a = g.uniform(-5, 5, 200)
    true = pendulum_step(s, a, env.params)
    d_true = np.stack(
        [(true[:, 0] - s[:, 0] + np.pi) % (2 * np.pi) - np.pi, true[:, 1] - s[:, 1]], -1
    )
    x = torch.as_tensor(np.concatenate([s, a[:, None]], -1))
    with torch.no_grad():
        d_pred = agent.dynamics.predict(x)[0].numpy()
    rmse = np.sqrt(((d_pred - d_true) ** 2).mean(0))
    assert rmse[0] < 0.01 and rmse[1] < 0.05, rmse  # changes are ~0.5 and ~1 in scale
    assert torch.isfinite(agent.value.targets).all()
    action = res(np.array([-np.pi, 0.0]))
    assert action.shape == (1,) and -5.0 <= action[0] <= 5.0
