"""The batched backup: the cached sweep path equals the plain one, step after step."""

from __future__ import annotations

import numpy as np
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent


def test_cached_grid_and_backup_equal_the_uncached_computation_during_learning():
    agent = pendulum_agent(0, value_points=30, n_actions=11, train_every=7, hyper_steps=5)
    env = PaperPendulum()
    obs, _ = env.reset(seed=0)
    qf = agent.q_function
    for t in range(40):
        a = agent.act(obs)
        nxt, _, _, _, _ = env.step(a)
        agent.observe(obs, a, nxt)  # adds, projections and hyperparameter rounds
        obs = nxt
        S, A = agent.value.inputs, agent.action_grid
        with torch.no_grad():
            cached = qf.backup(S, A, key=agent._sweep_key())
        with torch.enable_grad():  # the uncached path (it is what gradients go through)
            plain = qf.backup(S, A)
        assert torch.allclose(cached.q, plain.q.detach(), atol=1e-8, rtol=1e-10), t
    plan = qf.next_state._plan
    assert plan is not None and plan.reused + plan.extended > 0


def test_grid_without_key_is_not_cached():
    agent = pendulum_agent(0, value_points=10, n_actions=5)
    S, A = agent.value.inputs, agent.action_grid
    mu, var = agent.next_state.grid(S, A)
    mu2, var2 = agent.next_state(S.unsqueeze(1), A.unsqueeze(0))
    assert mu.shape == (10, 5, 2) and torch.allclose(mu, mu2) and torch.allclose(var, var2)
    assert agent.next_state._plan is None
    assert np.isfinite(mu.numpy()).all()
