"""The batched backup: the cached sweep path equals the plain one, step after step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent


@pytest.mark.parametrize("capacity", [None, (31, 10)])
def test_cached_grid_and_backup_equal_the_uncached_computation_during_learning(capacity):
    agent = pendulum_agent(
        0,
        value_points=30,
        n_actions=11,
        train_every=7,
        hyper_steps=5,
        capacity_value=capacity[0] if capacity else None,
        capacity_dynamics=capacity[1] if capacity else None,
    )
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
            cached = qf.backup(S, A)
        with torch.enable_grad():  # the uncached path (it is what gradients go through)
            plain = qf.backup(S, A)
        assert torch.allclose(cached.q, plain.q.detach(), atol=1e-8, rtol=1e-10), t
    plan = qf.next_state._plan
    assert plan is not None and plan.reused + plan.extended > 0
    if capacity:
        assert agent.value.n_evicted > 0 and agent.dynamics.n_evicted > 0


def test_grid_rebuilds_its_cache_for_other_queries():
    agent = pendulum_agent(0, value_points=10, n_actions=5)
    S, A = agent.value.inputs, agent.action_grid
    mu, var = agent.next_state.grid(S, A)
    mu2, var2 = agent.next_state(S.unsqueeze(1), A.unsqueeze(0))
    assert mu.shape == (10, 5, 2) and torch.allclose(mu, mu2) and torch.allclose(var, var2)
    plan = agent.next_state._plan
    # other actions: a new plan; other states (not a shifted, extended copy): a new plan
    agent.next_state.grid(S, A[:3])
    assert agent.next_state._plan is not plan
    plan = agent.next_state._plan
    agent.next_state.grid(S.flip(0), A[:3])
    assert agent.next_state._plan is not plan
    assert np.isfinite(mu.numpy()).all()


def test_variance_scale_scales_the_next_state_variance():
    a1 = pendulum_agent(0, value_points=10, n_actions=5)
    a0 = pendulum_agent(0, value_points=10, n_actions=5, variance_scale=0.0)
    for ag in (a1, a0):
        ag.dynamics.add(
            torch.zeros(3, 3, dtype=torch.float64) + torch.arange(3.0).view(3, 1),
            torch.zeros(3, 2, dtype=torch.float64),
        )
    S, A = a1.value.inputs, a1.action_grid
    mu1, var1 = a1.next_state.grid(S, A)
    mu0, var0 = a0.next_state.grid(S, A)
    assert torch.equal(mu0, mu1) and bool((var1 > 0).all()) and bool((var0 == 0).all())
    _, v0 = a0.next_state(S.unsqueeze(1), A.unsqueeze(0))
    assert bool((v0 == 0).all())
    with pytest.raises(ValueError, match="variance_scale"):
        pendulum_agent(0, value_points=0, variance_scale=-1.0)
