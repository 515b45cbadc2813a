"""The GPDP baseline: offline models from random resets, value iteration with the agent's backup."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.baselines.gpdp import run_gpdp, run_gpdp_seeds, solve_gpdp
from torchgpvi.envs import PaperPendulum, pendulum_step
from torchgpvi.errors import InputValidationError
from torchgpvi.presets import gpdp_agent
from torchgpvi.utils import wrap_angle


def make(points):
    return gpdp_agent(points, hyper_steps=20)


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
    dphi = wrap_angle(torch.as_tensor(true[:, 0] - s[:, 0])).numpy()
    d_true = np.stack([dphi, true[:, 1] - s[:, 1]], -1)
    x = torch.as_tensor(np.concatenate([s, a[:, None]], -1))
    with torch.no_grad():
        d_pred = agent.dynamics.predict(x)[0].numpy()
    rmse = np.sqrt(((d_pred - d_true) ** 2).mean(0))
    assert rmse[0] < 0.01 and rmse[1] < 0.05, rmse  # changes are ~0.5 and ~1 in scale
    assert torch.isfinite(agent.value.targets).all()
    action = res(np.array([-np.pi, 0.0]))
    assert action.shape == (1,) and -5.0 <= action[0] <= 5.0


def test_gpdp_tiny_run_is_seeded_and_evaluated():
    kw = {"n_states": 40, "max_sweeps": 3, "dynamics_steps": 30, "hyper_steps": 10}
    a, b = run_gpdp(0, **kw), run_gpdp(0, **kw)
    c = run_gpdp(1, **kw)
    assert a.sweeps == 3 and not a.converged and a.eval_states.shape == (50, 2)
    assert a.eval_error == b.eval_error and a.eval_error != c.eval_error
    assert a.eval_error == pytest.approx(float(np.sum(a.eval_states[:, 0] ** 2)))
    s = run_gpdp_seeds([0, 1], **kw)
    assert [r.seed for r in s.runs] == [0, 1]
    np.testing.assert_array_equal(s.errors, [a.eval_error, c.eval_error])
    with pytest.raises(InputValidationError, match="n_states"):
        run_gpdp(0, n_states=1)


def test_gpdp_agent_keeps_the_papers_400_states_and_every_transition():
    """GPDP has no support budgets: the paper's 400 sampled states all become GP^v's support
    and all 400 transitions GP^d's (the online preset's budgets of 250 and 150 rejected the
    400 states before)."""
    g = np.random.default_rng(0)
    pts = np.stack([g.uniform(-np.pi, np.pi, 400), g.uniform(-6, 6, 400)], -1)
    agent = gpdp_agent(pts)
    assert len(agent.value) == 400
    assert agent.value.capacity is None and agent.dynamics.capacity is None
    x = np.concatenate([pts, g.uniform(-5, 5, (400, 1))], -1)
    for row in x:
        agent.dynamics.observe(row, np.zeros(2))
    assert len(agent.dynamics) == 400


def test_gpdp_runs_to_its_tolerance_only_after_gp_v_was_fitted_and_ends_at_a_fixed_point():
    """GP^v's hyperparameters are fitted (every 5 sweeps for the first 10), then kept: the
    sweeps converge (cheaply: the backup's linear map is reused) and the last targets are
    their own backup to the tolerance; the reported bound is gamma / (1 - gamma) x change.
    With the initial hyperparameters the backup would "converge" at once, before any fit."""
    kw = {"state_low": [-np.pi, -6.0], "state_high": [np.pi, 6.0], "n_states": 60, "seed": 0}
    fit = solve_gpdp(
        PaperPendulum(),
        lambda p: gpdp_agent(p, hyper_steps=10, gamma=0.95),
        max_sweeps=2000,
        tol=1e-8,
        train_every=5,
        train_sweeps=10,
        dynamics_steps=30,
        **kw,
    )
    agent = fit.agent
    assert 10 < fit.sweeps < 2000 and fit.last_change < 1e-8
    assert fit.error_bound == pytest.approx(0.95 / 0.05 * fit.last_change)
    assert agent.value.n_trained == 2 and agent.q_function.operator_hits > fit.sweeps - 15
    y = agent.value.targets.clone()
    agent.sweep()
    assert (agent.value.targets - y).abs().max() <= 1e-8 * y.abs().max()
