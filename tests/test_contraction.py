"""The averaging value read-out makes the backup a contraction by construction (issue 29):
checked numerically on random data (the sup-norm ratio of two backups, the spectral radius and
the inf-norm of the greedy operator), against the GP read-out on the same data, and on short
runs of both presets (the guard's clip never fires)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.envs import Blimp, PaperPendulum
from torchgpvi.presets import blimp_agent, pendulum_agent
from torchgpvi.rollout import rollout
from torchgpvi.testing import scenario_agent


def _random_agent(seed: int, form: str, gamma: float = 0.995):
    """A pendulum agent on random data with an interpolating GP^v (short lengthscales, tiny
    noise, a large signal: the regime where the GP read-out expands)."""
    g = torch.Generator().manual_seed(seed)
    agent, _ = scenario_agent(
        40,
        60,
        11,
        seed=seed,
        value_bounds=False,
        value_noise_floor=1e-6,
        value_form=form,
        gamma=gamma,
    )
    ell = (0.3 + 2.0 * torch.rand(1, 2, generator=g, dtype=torch.float64)).tolist()
    agent.value.gp.set_hyperparameters(lengthscale=ell, outputscale=1e4, noise=1e-4)
    y = -200.0 * torch.rand(40, 1, generator=g, dtype=torch.float64)
    agent.value.set_targets(y)
    return agent, g


def _backup(agent, y: torch.Tensor) -> torch.Tensor:
    agent.value.set_targets(y.unsqueeze(-1))
    with torch.no_grad():
        return agent.q_function.backup(agent.value.inputs, agent.action_grid).values


def _largest_ratio(agent, g, pairs: int = 10) -> float:
    """max over random target pairs of ||T y1 - T y2||_inf / ||y1 - y2||_inf."""
    m = len(agent.value)
    worst = 0.0
    for _ in range(pairs):
        y1 = -300.0 * torch.rand(m, generator=g, dtype=torch.float64)
        y2 = y1 + 50.0 * torch.randn(m, generator=g, dtype=torch.float64)
        ratio = (_backup(agent, y1) - _backup(agent, y2)).abs().max() / (y1 - y2).abs().max()
        worst = max(worst, float(ratio))
    return worst


@pytest.mark.parametrize("seed", range(4))
def test_the_averager_backup_is_a_gamma_contraction_on_random_data(seed):
    agent, g = _random_agent(seed, "averager")
    gamma = agent.config.gamma
    assert _largest_ratio(agent, g) <= gamma * (1 + 1e-12)
    qf = agent.q_function
    with torch.no_grad():
        greedy = qf.backup(agent.value.inputs, agent.action_grid).actions
        A, _ = qf.policy_operator(greedy)
    assert bool((A >= 0).all())
    assert torch.allclose(A.sum(1), torch.full_like(A[:, 0], gamma), rtol=1e-12)
    assert float(A.abs().sum(1).max()) <= gamma * (1 + 1e-12)  # ||A||_inf
    rho = torch.linalg.eigvals(A).abs().max()  # numerically, not from the formula
    assert float(rho) == pytest.approx(gamma, rel=1e-9)
    assert agent.backup_spectral_radius() == pytest.approx(gamma, rel=1e-9)


def test_the_gp_read_out_expands_on_the_same_data():
    """The test above can fail: the GP read-out on the same random data expands."""
    radii, ratios = [], []
    for seed in range(4):
        agent, g = _random_agent(seed, "gp")
        radii.append(agent.backup_spectral_radius())
        ratios.append(_largest_ratio(agent, g))
    assert max(radii) > 1.0 and max(ratios) > 1.0, (radii, ratios)


def test_far_from_the_data_the_averager_reads_the_targets_mean():
    agent, _ = _random_agent(0, "averager")
    y = agent.value.targets[:, 0]
    far = torch.tensor([[0.0, 60.0], [1.0, -80.0]], dtype=torch.float64)  # |omega| >> ell
    v = agent.q_function.value_at(far)
    assert torch.allclose(v, y.mean().expand(2), rtol=1e-9)
    near = agent.value.inputs[:3]
    vn = agent.q_function.value_at(near)
    assert bool((vn >= y.min() - 1e-9).all() and (vn <= y.max() + 1e-9).all())


@pytest.mark.parametrize("system", ["pendulum", "blimp"])
def test_with_the_averager_the_guard_never_clips_and_rho_is_gamma(system):
    """The presets with ``value_form="averager"`` (not the default: on Pendulum-v1 through
    ``from_env`` GP^v's lengthscales grew to 67 and V went flat, ``docs/algorithm.md``)."""
    kw = {"background": False, "value_form": "averager"}
    if system == "pendulum":
        agent, env, steps = pendulum_agent(0, **kw), PaperPendulum(), 30
    else:
        agent, env, steps = blimp_agent(0, **kw), Blimp(), 30
    clipped = []

    def learn(s, a, s1):
        info = agent.observe(s, a, s1)
        clipped.append(info.clipped_fraction)
        return info

    class Learner:
        observe = staticmethod(learn)

    rollout(env, agent.act, learner=Learner(), max_steps=steps, seed=0)
    assert len(clipped) == steps and max(clipped) == 0.0
    assert agent.divergences == 0
    rho = agent.backup_spectral_radius()
    assert rho == pytest.approx(agent.config.gamma, rel=1e-9)
    assert float(agent.value.targets.max()) <= 0.0  # rewards <= 0: no positive value
    assert np.isfinite(rho)
