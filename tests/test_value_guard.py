"""The value guard: a diverging backup is detected, reported once per sweep and clipped; a
bounded agent is never reported; non-finite sweeps are not applied; raise mode raises."""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi.config import GuardConfig
from torchgpvi.errors import DivergenceError, DivergenceWarning
from torchgpvi.logging import MemoryLogger
from torchgpvi.testing import scenario_agent
from torchgpvi.value_guard import ValueGuard


def _diverging_agent(**kw):
    """Unbounded values, a GP^v whose backup has spectral radius > 1 (measured: 2.1)."""
    agent, _ = scenario_agent(
        40, 60, 11, **{"value_bounds": False, "value_noise_floor": 1e-6, "value_form": "gp", **kw}
    )
    agent.value.gp.set_hyperparameters(lengthscale=[[2.0, 6.0]], outputscale=1e4, noise=1e-4)
    return agent


def _bound(agent):
    return (
        agent.config.guard.divergence_factor * agent.guard.reward_scale / (1 - agent.config.gamma)
    )


def test_a_diverging_value_function_is_detected_reported_and_clipped():
    agent = _diverging_agent()
    assert agent.backup_spectral_radius() > 1.0
    with pytest.warns(DivergenceWarning, match="diverging") as rec:
        for _ in range(300):
            frac = agent.sweep()
            if agent.divergences:
                break
    assert agent.divergences == 1 and 0.0 < frac <= 1.0
    assert "clipped" in str(rec[0].message)
    v = agent.value.targets
    # clipped to the bound, which lies far beyond the true values' max|r| / (1 - gamma)
    assert float(v.abs().max()) == pytest.approx(_bound(agent), rel=1e-12)
    assert _bound(agent) > 9.9 * agent.guard.reward_scale / (1 - agent.config.gamma)
    # it stays bounded however long it runs
    with pytest.warns(DivergenceWarning):
        for _ in range(200):
            agent.sweep()
        assert agent.divergences > 1  # the deferred reports, when the host looks
    assert bool(torch.isfinite(agent.value.targets).all())
    assert float(agent.value.targets.abs().max()) <= 1.001 * _bound(agent)


def test_non_finite_targets_are_not_applied(monkeypatch):
    agent = _diverging_agent()
    agent.sweep()
    before = agent.value.targets.clone()
    real = agent.q_function.sweep

    def poisoned(A, **kw):
        res = real(A, **kw)
        vals = res.values.clone()
        vals[0] = math.nan
        return type(res)(vals, res.actions, res.q, res.expected_reward)

    monkeypatch.setattr(agent.q_function, "sweep", poisoned)
    with pytest.warns(DivergenceWarning, match="not applied"):
        assert agent.sweep() == 1.0
        assert agent.divergences == 1  # reported when the host looks
    assert torch.equal(agent.value.targets, before)


def test_divergence_raise_mode_raises_and_keeps_the_targets():
    agent = _diverging_agent(divergence="raise")
    with pytest.raises(DivergenceError, match="diverging"):
        for _ in range(300):
            before = agent.value.targets.clone()
            agent.sweep()
    assert torch.equal(agent.value.targets, before)


def test_a_contracting_backup_is_never_reported_and_stays_below_the_upper_bound():
    agent, _ = scenario_agent(40, 60, 11)  # GP^v hyperparameters of a contracting backup
    assert agent.backup_spectral_radius() < 1.0
    for _ in range(100):
        agent.sweep()
    assert agent.divergences == 0
    assert float(agent.value.targets.max()) <= 0.0  # the upper bound sup r / (1 - gamma) = 0


def test_guard_on_known_numbers():
    """Rewards in [-2, 1], gamma 0.5: values projected onto [-4, 2]; the divergence bound is
    factor x max|I_R| / (1 - gamma) = 10 x 3 / 0.5 = 60."""
    guard = ValueGuard(GuardConfig(), (-2.0, 1.0), 0.5)
    log = MemoryLogger()
    ir = torch.tensor([[-3.0, 0.5]])
    out = guard.check(torch.tensor([-5.0, 0.0, 3.0, 1.0]), ir, torch.zeros(4))
    assert torch.equal(out.values, torch.tensor([-4.0, 0.0, 2.0, 1.0]))
    assert out.clipped_fraction == 0.5 and guard.divergence_bound == 60.0
    assert not out.diverged
    unbounded = ValueGuard(GuardConfig(bounds=False), (-2.0, 1.0), 0.5)
    out = unbounded.check(torch.tensor([-100.0, 10.0]), ir, torch.zeros(2))
    assert torch.equal(out.values, torch.tensor([-60.0, 10.0])) and out.clipped_fraction == 0.5
    assert out.diverged and out.peak == 100.0 and unbounded.divergences == 0  # not looked at
    unbounded.defer(out)
    with pytest.warns(DivergenceWarning, match="100"):
        unbounded.flush(log)
    assert unbounded.divergences == 1
    # a non-finite sweep keeps the previous targets
    out = unbounded.check(torch.tensor([float("nan"), 1.0]), ir, torch.tensor([7.0, 8.0]))
    assert torch.equal(out.values, torch.tensor([7.0, 8.0])) and out.clipped_fraction == 1.0
