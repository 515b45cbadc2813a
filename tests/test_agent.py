"""OnlineValueIteration: backup against Monte Carlo, determinism, checkpoints, bad input."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import CheckpointError, DivergenceError, DivergenceWarning
from torchgpvi.presets import pendulum_agent
from torchgpvi.rewards import QuadraticReward
from torchgpvi.training import run_episode, train
from torchgpvi.value_iteration import refine_actions


def run(agent: OnlineValueIteration, steps: int, seed: int = 0, env=None):
    env = env or PaperPendulum()
    s, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = agent.act(s)
        s1, *_ = env.step(a)
        agent.observe(s, a, s1)
        out.append(a.copy())
        s = s1
    return np.array(out), s


@pytest.fixture(scope="module")
def trained():
    agent = pendulum_agent(3, value_points=40)
    run(agent, 60, seed=3)
    return agent


def snapshot(agent: OnlineValueIteration):
    return (
        agent.dynamics.inputs.clone(),
        agent.dynamics.targets.clone(),
        agent.value.inputs.clone(),
        agent.value.targets.clone(),
        {k: v.clone() for k, v in agent.state_dict().items() if isinstance(v, torch.Tensor)},
        agent.generator.get_state().clone(),
        agent.num_steps,
    )


def assert_same(a, b):
    for x, y in zip(a[:4], b[:4]):
        assert torch.equal(x, y)
    assert a[4].keys() == b[4].keys() and all(torch.equal(a[4][k], b[4][k]) for k in a[4])
    assert torch.equal(a[5], b[5]) and a[6] == b[6]


def test_backup_matches_monte_carlo(trained):
    """Q(s, a) = E[r(s') + gamma V(s')] with s' ~ N(mu^d, var^d): closed form vs sampling."""
    g = torch.Generator().manual_seed(0)
    S = trained.value.inputs[:3]
    A = trained.action_grid[::8]
    with torch.no_grad():
        res = trained.q_function.backup(S, A)
        mu, var = trained.next_state(S.unsqueeze(1), A.unsqueeze(0))  # 3 x 3 x 2
        n = 100_000
        for i in range(S.shape[0]):
            for j in range(A.shape[0]):
                x = mu[i, j] + var[i, j].sqrt() * torch.randn(n, 2, generator=g, dtype=mu.dtype)
                vals = trained.reward(x) + trained.config.gamma * trained.value.predict(x)[0]
                se = vals.std() / math.sqrt(n)
                assert abs(float(res.q[i, j] - vals.mean())) < 4 * float(se) + 1e-9


def test_backup_is_batched_equal_to_per_point(trained):
    S = trained.value.inputs[:6]
    with torch.no_grad():
        res = trained.q_function.backup(S, trained.action_grid)
        for i in range(6):
            q, _ = trained.q_function(S[i].unsqueeze(0), trained.action_grid)
            assert torch.allclose(q, res.q[i], atol=1e-10)
        assert torch.equal(res.values, res.q.max(dim=1).values)


def test_q_gradient_matches_finite_differences(trained):
    s = trained.value.inputs[:3]
    a = torch.tensor([[1.0], [-2.0], [3.3]], dtype=torch.float64, requires_grad=True)
    q, _ = trained.q_function(s, a)
    (grad,) = torch.autograd.grad(q.sum(), a)
    h = 1e-5
    with torch.no_grad():
        fd = (trained.q_function(s, a + h)[0] - trained.q_function(s, a - h)[0]) / (2 * h)
    assert torch.allclose(grad[:, 0], fd, rtol=1e-4, atol=1e-6)


def test_gradient_refinement_never_worse_and_in_bounds(trained):
    S = trained.value.inputs[:8]
    with torch.no_grad():
        res = trained.q_function.backup(S, trained.action_grid)
    a, q = refine_actions(
        trained.q_function, S, res.actions, trained.action_low, trained.action_high
    )
    assert torch.all(q >= res.values - 1e-9 * res.values.abs().clamp_min(1.0))  # round-off
    assert torch.all((a >= -5.0) & (a <= 5.0))
    with torch.no_grad():
        assert torch.allclose(trained.q_function(S, a)[0], q, atol=1e-10)


def test_same_seed_same_run():
    runs = []
    for _ in range(2):
        agent = pendulum_agent(1, value_points=30)
        actions, final = run(agent, 45, seed=1)
        runs.append((actions, final, agent.value.targets.clone(), agent.dynamics.hyperparameters()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert torch.equal(runs[0][2], runs[1][2])
    assert torch.equal(runs[0][3].lengthscale, runs[1][3].lengthscale)


def test_save_load_round_trip_mid_run(tmp_path):
    agent = pendulum_agent(2, value_points=30, action_selection="gradient", gradient_steps=3)
    run(agent, 25, seed=2)
    path = tmp_path / "agent.pt"
    agent.save(path)
    loaded = OnlineValueIteration.load(path)
    assert_same(snapshot(agent), snapshot(loaded))
    assert loaded.config == agent.config
    # the loaded agent continues exactly as the original: same exploration draws, same learning.
    # (Factors are derived state: the original's were extended incrementally and differ from a
    # fresh factorisation by round-off, which can flip an argmax; refactorise both.)
    agent.dynamics.gp.refresh()
    agent.value.gp.refresh()
    env1, env2 = PaperPendulum(), PaperPendulum()
    a1, s1 = run(agent, 15, seed=9, env=env1)
    a2, s2 = run(loaded, 15, seed=9, env=env2)
    assert np.array_equal(a1, a2) and np.array_equal(s1, s2)
    assert torch.equal(agent.value.targets, loaded.value.targets)
    # weights_only: a plain torch.load with weights_only=True reads it
    ck = torch.load(path, weights_only=True)
    assert ck["format"] == "torchgpvi.OnlineValueIteration"


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    agent = pendulum_agent(0, value_points=10)
    path = tmp_path / "agent.pt"
    agent.save(path)
    good = path.read_bytes()
    run(agent, 5)

    def crash(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        agent.save(path)
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["agent.pt"]


def test_corrupt_and_foreign_checkpoints_are_rejected_without_running_code(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match="path"):
        OnlineValueIteration.load(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not a torchgpvi"):
        OnlineValueIteration.load(foreign)
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": "torchgpvi.OnlineValueIteration", "x": Evil()}, f)
    with pytest.raises(CheckpointError):
        OnlineValueIteration.load(evil)
    assert not marker.exists()
    truncated = tmp_path / "trunc.pt"
    agent = pendulum_agent(0, value_points=5)
    agent.save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(CheckpointError):
        OnlineValueIteration.load(truncated)


@pytest.mark.parametrize(
    "call,name",
    [
        (lambda ag: ag.act([float("nan"), 0.0]), "state"),
        (lambda ag: ag.act([0.0, 0.0, 0.0]), "state"),
        (lambda ag: ag.act("up"), "state"),
        (lambda ag: ag.observe([0.0, 0.0], [7.0], [0.1, 0.0]), "action"),
        (lambda ag: ag.observe([0.0, 0.0], [float("inf")], [0.1, 0.0]), "action"),
        (lambda ag: ag.observe([0.0, 0.0], [1.0, 2.0], [0.1, 0.0]), "action"),
        (lambda ag: ag.observe([0.0, 0.0], [1.0], [0.1, float("nan")]), "next_state"),
        (lambda ag: ag.observe([0.0], [1.0], [0.1, 0.0]), "state"),
    ],
)
def test_bad_input_raises_naming_the_argument_and_changes_nothing(call, name):
    agent = pendulum_agent(4, value_points=20)
    run(agent, 12, seed=4)
    before = snapshot(agent)
    with pytest.raises(ValueError, match=name):
        call(agent)
    assert_same(before, snapshot(agent))


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"gamma": 1.0}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"nu_dynamics": -1.0}, "nu_dynamics"),
        ({"nu_value": float("nan")}, "nu_value"),
        ({"epsilon": 1.5}, "epsilon"),
        ({"n_actions": 1}, "n_actions"),
        ({"capacity_value": 0}, "capacity_value"),
        ({"value_noise_ratio": -0.01}, "value_noise_ratio"),
        ({"value_noise_ratio": 2.0}, "value_noise_ratio"),
        ({"action_selection": "random"}, "action_selection"),
        ({"bogus": 1}, "settings"),
    ],
)
def test_bad_settings_are_rejected(kwargs, name):
    with pytest.raises(ValueError, match=name):
        OnlineValueIteration(2, [-5.0], [5.0], QuadraticReward([1.0, 1.0]), **kwargs)


def test_works_on_gymnasiums_own_pendulum():
    """Gymnasium's Pendulum-v1 observes (cos, sin, omega): map it to the state (theta, omega)."""
    env = gym.make("Pendulum-v1", max_episode_steps=20)
    agent = OnlineValueIteration(
        2, [-2.0], [2.0], QuadraticReward([1.0, 0.1], periodic=[0]), periodic=[0], n_actions=11
    )

    def to_state(obs):
        return np.array([math.atan2(obs[1], obs[0]), obs[2]])

    records = train(env, agent, 2, obs_to_state=to_state, seed=0)
    assert [r.steps for r in records] == [20, 20]
    assert len(agent.dynamics) > 0 and len(agent.value) > 0
    assert torch.isfinite(agent.value.targets).all()
    ret, times, states = run_episode(env, agent, learn=False, explore=False, obs_to_state=to_state)
    assert states.shape == (21, 2) and np.isfinite(ret)


def test_background_training_fault_is_reported_and_control_continues():
    import time
    import warnings

    from torchgpvi.errors import TorchGPVIWarning

    agent = pendulum_agent(6, value_points=20, background=True)
    try:
        run(agent, 10, seed=6)
        # stop first: a round that finished as the thread stopped is applied by stop_training,
        # so what is in use now is the last good set the fault must not disturb
        agent.stop_training()
        good = agent.value.hyperparameters().lengthscale.clone()

        def boom(model, steps, lr):
            raise RuntimeError("injected trainer fault")

        for tr in agent.trainers.values():
            tr.fit_fn = boom
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            deadline = time.time() + 20
            while not agent.trainer_errors and time.time() < deadline:
                run(agent, 2, seed=7)
                time.sleep(0.05)
        assert agent.trainer_errors, "the fault never reached the agent"
        assert any(issubclass(w.category, TorchGPVIWarning) for w in caught)
        assert torch.equal(agent.value.hyperparameters().lengthscale, good)
        a = agent.act(np.array([0.1, 0.0]), explore=False)  # still controlling
        assert a.shape == (1,) and np.isfinite(a).all()
        for tr in agent.trainers.values():
            tr.fit_fn = lambda m, s, lr: m.fit(steps=s, lr=lr)
        rounds = {name: len(tr.history) for name, tr in agent.trainers.items()}
        agent.restart_training()
        deadline = time.time() + 30
        while time.time() < deadline and all(
            tr.failed or len(tr.history) == rounds[name] for name, tr in agent.trainers.items()
        ):
            run(agent, 2, seed=8)
    finally:
        agent.close()
    # the restarted trainers complete new rounds
    assert any(len(tr.history) > rounds[name] for name, tr in agent.trainers.items())


def test_stop_training_applies_a_result_offered_as_the_thread_ended():
    agent = pendulum_agent(6, value_points=20, background=False)
    try:
        run(agent, 10, seed=6)
        trained = agent.value.gp.spawn(agent.value.gp.train_x[:0], agent.value.gp.train_y[:0])
        trained.set_hyperparameters(lengthscale=torch.tensor([[0.7, 2.5]], dtype=torch.float64))
        agent.value.offer_hyperparameters(trained.state_dict())  # as a round ending does
        agent.stop_training()
        assert agent.value._pending is None  # in use now, not at some later call
        torch.testing.assert_close(
            agent.value.gp.hyperparameters().lengthscale,
            torch.tensor([[0.7, 2.5]], dtype=torch.float64),
        )
    finally:
        agent.close()


def test_value_noise_ratio_bounds_gp_v_and_is_saved(tmp_path):
    free = pendulum_agent(3, value_points=20)
    run(free, 30, seed=3)  # three synchronous training rounds
    h = free.value.hyperparameters()
    assert float(h.noise / h.outputscale) < 0.01  # the likelihood alone: far below the bound
    agent = pendulum_agent(3, value_points=20, value_noise_ratio=0.02)
    run(agent, 30, seed=3)
    h = agent.value.hyperparameters()
    assert agent.trainers["value"].history
    assert float(h.noise / h.outputscale) == pytest.approx(0.02, rel=1e-6)  # held at the bound
    assert agent.trainers["dynamics"].min_noise_ratio == 0.0  # GP^d is not affected
    agent.save(tmp_path / "a.pt")
    assert OnlineValueIteration.load(tmp_path / "a.pt").config.value_noise_ratio == 0.02


def _diverging_agent(**kw):
    """Unbounded values, a GP^v whose backup has spectral radius > 1 (measured: 2.1)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from _scenario import scenario_agent

    agent, _ = scenario_agent(
        40, 60, 11, **{"value_bounds": "none", "value_noise_floor": 1e-6, **kw}
    )
    agent.value.gp.set_hyperparameters(lengthscale=[[2.0, 6.0]], outputscale=1e4, noise=1e-4)
    return agent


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
    bound = agent.config.divergence_factor * agent._reward_scale / (1 - agent.config.gamma)
    v = agent.value.targets
    # clipped to the bound, which lies far beyond the true values' max|r| / (1 - gamma)
    assert float(v.abs().max()) == pytest.approx(bound, rel=1e-12)
    assert bound > 9.9 * agent._reward_scale / (1 - agent.config.gamma)
    # it stays bounded however long it runs
    with pytest.warns(DivergenceWarning):
        for _ in range(200):
            agent.sweep()
    assert bool(torch.isfinite(agent.value.targets).all())
    assert float(agent.value.targets.abs().max()) <= 1.001 * (
        agent.config.divergence_factor * agent._reward_scale / (1 - agent.config.gamma)
    )


def test_non_finite_targets_are_not_applied(monkeypatch):
    agent = _diverging_agent()
    agent.sweep()
    before = agent.value.targets.clone()
    real = agent.q_function.backup

    def poisoned(S, A):
        res = real(S, A)
        vals = res.values.clone()
        vals[0] = math.nan
        return type(res)(vals, res.actions, res.q, res.expected_reward)

    monkeypatch.setattr(agent.q_function, "backup", poisoned)
    with pytest.warns(DivergenceWarning, match="not applied"):
        assert agent.sweep() == 1.0
    assert torch.equal(agent.value.targets, before)


def test_divergence_raise_mode_raises_and_keeps_the_targets():
    agent = _diverging_agent(divergence="raise")
    with pytest.raises(DivergenceError, match="diverging"):
        for _ in range(300):
            before = agent.value.targets.clone()
            agent.sweep()
    assert torch.equal(agent.value.targets, before)


def test_a_bounded_agent_does_not_report_divergence():
    agent = _diverging_agent(value_bounds="both")
    agent.value.gp.set_hyperparameters(lengthscale=[[2.0, 6.0]], outputscale=1e4, noise=1e-4)
    for _ in range(100):
        agent.sweep()
    assert agent.divergences == 0


def test_dynamics_projection_setting_is_used_and_saved(tmp_path):
    agent = pendulum_agent(0, value_points=5, dynamics_projection="none")
    assert agent.dynamics.projection == "none"
    agent.save(tmp_path / "a.pt")
    assert OnlineValueIteration.load(tmp_path / "a.pt").dynamics.projection == "none"
    with pytest.raises(ValueError, match="dynamics_projection"):
        pendulum_agent(0, value_points=5, dynamics_projection="kalman")
