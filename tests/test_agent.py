"""OnlineValueIteration: the backup against Monte Carlo, determinism, dtypes and devices,
bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.rewards import QuadraticReward
from torchgpvi.rollout import greedy, rollout
from torchgpvi.testing import DTYPES, agent_state, assert_same_state, devices, tolerances
from torchgpvi.value_iteration import refine_actions


def run(agent: OnlineValueIteration, steps: int, seed: int = 0, env=None):
    """``steps`` learning steps from ``env.reset(seed=seed)``: (actions, final state)."""
    traj = rollout(env or PaperPendulum(), agent.act, learner=agent, max_steps=steps, seed=seed)
    return traj.actions, traj.states[-1]


@pytest.fixture(scope="module")
def trained():
    agent = pendulum_agent(3, background=False, value_points=40)
    run(agent, 60, seed=3)
    return agent


@pytest.fixture(scope="module")
def trained_gp():
    agent = pendulum_agent(3, background=False, value_points=40, value_form="gp")
    run(agent, 60, seed=3)
    return agent


@pytest.fixture(scope="module")
def trained_avg():
    agent = pendulum_agent(3, background=False, value_points=40, value_form="averager")
    run(agent, 60, seed=3)
    return agent


def _samples(mu, var, n, g):
    return mu + var.sqrt() * torch.randn(n, mu.shape[-1], generator=g, dtype=mu.dtype)


def test_backup_matches_monte_carlo_gp_read_out(trained_gp):
    """Q(s, a) = E[r(s') + gamma V(s')] with s' ~ N(mu^d, var^d): closed form vs sampling."""
    trained = trained_gp
    g = torch.Generator().manual_seed(0)
    S = trained.value.inputs[:3]
    A = trained.action_grid[::8]
    with torch.no_grad():
        res = trained.q_function.backup(S, A)
        mu, var = trained.next_state(S.unsqueeze(1), A.unsqueeze(0))  # 3 x 3 x 2
        n = 100_000
        for i in range(S.shape[0]):
            for j in range(A.shape[0]):
                x = _samples(mu[i, j], var[i, j], n, g)
                vals = trained.reward(x) + trained.config.gamma * trained.value.predict(x)[0][:, 0]
                se = vals.std() / math.sqrt(n)
                assert abs(float(res.q[i, j] - vals.mean())) < 4 * float(se) + 1e-9


def test_backup_matches_monte_carlo_averager(trained_avg):
    """The averager's two kernel sums ``E[k(s', X)] y`` and ``E[k(s', X)] 1`` and ``I_R``
    against sampling ``s'`` and evaluating the plain kernel; Q is then the read-out
    ``I_R + gamma (N + c ybar) / (D + c)`` of those sums (to round-off)."""
    trained = trained_avg
    assert trained.q_function.form == "averager"
    g = torch.Generator().manual_seed(0)
    S = trained.value.inputs[:3]
    A = trained.action_grid[::8]
    fv = trained.value.gp.factor()
    y = trained.value.targets[:, 0]
    c = trained.config.value.prior_weight * float(fv.prior_var[0])
    with torch.no_grad():
        res = trained.q_function.backup(S, A)
        mu, var = trained.next_state(S.unsqueeze(1), A.unsqueeze(0))  # 3 x 3 x 2
        n = 40_000
        for i in range(S.shape[0]):
            for j in range(A.shape[0]):
                x = _samples(mu[i, j], var[i, j], n, g)
                k = fv.cross_kernel(x)[0]  # n x m, the kernel itself (no eq. 8)
                num, den, ir = k @ y, k.sum(1), trained.reward(x)
                for v in (num, den, ir):
                    assert v.std() > 0
                closed = res.q[i, j]
                sampled = ir.mean() + trained.config.gamma * (num.mean() + c * y.mean()) / (
                    den.mean() + c
                )
                # the error of a ratio of means, to first order
                se_n, se_d = num.std() / math.sqrt(n), den.std() / math.sqrt(n)
                ratio = (num.mean() + c * y.mean()) / (den.mean() + c)
                se = ir.std() / math.sqrt(n) + (se_n + abs(ratio) * se_d) / (den.mean() + c)
                assert abs(float(closed - sampled)) < 4 * float(se) + 1e-9, (i, j)


@pytest.fixture(scope="module")
def trained_at(trained, tmp_path_factory):
    """``trained`` (float64, CPU), loaded onto a device and moved to a dtype (cached)."""
    path = tmp_path_factory.mktemp("trained") / "agent.pt"
    trained.save(path)
    cache: dict[tuple[torch.dtype, str], OnlineValueIteration] = {}

    def get(dtype: torch.dtype, device: str) -> OnlineValueIteration:
        if (dtype, device) not in cache:
            agent = OnlineValueIteration.load(path, device=device)
            agent.to(dtype)
            assert agent.dtype == dtype and agent.value.inputs.device.type == device
            cache[dtype, device] = agent
        return cache[dtype, device]

    return get


def test_backup_is_batched_equal_to_per_point(trained_at, dtype, device):
    agent = trained_at(dtype, device)
    S = agent.value.inputs[:6]
    tol = tolerances(dtype, loose=True)
    with torch.no_grad():
        res = agent.q_function.backup(S, agent.action_grid)
        assert res.q.dtype == dtype and res.q.device.type == device
        for i in range(6):
            q, _ = agent.q_function(S[i].unsqueeze(0), agent.action_grid)
            scale = float(res.q[i].abs().max())
            torch.testing.assert_close(
                q.reshape(res.q[i].shape), res.q[i], rtol=0, atol=tol.rtol * scale + tol.atol
            )
        assert torch.equal(res.values, res.q.max(dim=1).values)
    if dtype == torch.float32 or device != "cpu":  # the same backup as the float64 CPU one
        with torch.no_grad():
            ref = trained_at(torch.float64, "cpu").q_function.backup(
                S.to("cpu", torch.float64), trained_at(torch.float64, "cpu").action_grid
            )
        scale = float(ref.q.abs().max())
        err = float((res.q.cpu().double() - ref.q).abs().max())
        assert err <= (1e-3 if dtype == torch.float32 else 1e-9) * scale


def test_q_gradient_matches_finite_differences(trained):
    s = trained.value.inputs[:3]
    a = torch.tensor([[1.0], [-2.0], [3.3]], dtype=torch.float64, requires_grad=True)
    q, _ = trained.q_function(s, a)
    (grad,) = torch.autograd.grad(q.sum(), a)
    h = 1e-5
    with torch.no_grad():
        fd = (trained.q_function(s, a + h)[0] - trained.q_function(s, a - h)[0]) / (2 * h)
    assert torch.allclose(grad[:, 0], fd, rtol=1e-4, atol=1e-6)


def test_gradient_refinement_never_worse_and_in_bounds(trained_at, dtype, device):
    agent = trained_at(dtype, device)
    S = agent.value.inputs[:8]
    with torch.no_grad():
        res = agent.q_function.backup(S, agent.action_grid)
    a, q = refine_actions(agent.q_function, S, res.actions, agent.action_low, agent.action_high)
    assert a.dtype == q.dtype == dtype and a.device.type == q.device.type == device
    eps = torch.finfo(dtype).eps * 1e3  # round-off of Q's sums, relative
    assert torch.all(q >= res.values - eps * res.values.abs().clamp_min(1.0))
    assert torch.all((a >= -5.0) & (a <= 5.0))
    with torch.no_grad():
        q_again = agent.q_function(S, a)[0]
    torch.testing.assert_close(q_again, q, rtol=tolerances(dtype).rtol, atol=1e-10)


def test_same_seed_same_run():
    runs = []
    for _ in range(2):
        agent = pendulum_agent(1, background=False, value_points=30)
        actions, final = run(agent, 45, seed=1)
        runs.append((actions, final, agent.value.targets.clone(), agent.dynamics.hyperparameters()))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert torch.equal(runs[0][2], runs[1][2])
    assert torch.equal(runs[0][3].lengthscale, runs[1][3].lengthscale)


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
    agent = pendulum_agent(4, background=False, value_points=20)
    run(agent, 12, seed=4)
    before = agent_state(agent)
    with pytest.raises(ValueError, match=name):
        call(agent)
    assert_same_state(before, agent_state(agent))


def test_works_on_gymnasiums_own_pendulum():
    """Gymnasium's Pendulum-v1 observes (cos, sin, omega): map it to the state (theta, omega)."""
    env = gym.make("Pendulum-v1", max_episode_steps=20)
    agent = OnlineValueIteration(
        reward=QuadraticReward([1.0, 0.1], periodic=[0]),
        background=False,
        state_dim=2,
        action_low=[-2.0],
        action_high=[2.0],
        periodic=[0],
        n_actions=11,
    )

    def to_state(obs):
        return np.array([math.atan2(obs[1], obs[0]), obs[2]])

    for episode in range(2):
        traj = rollout(env, agent.act, learner=agent, obs_to_state=to_state, seed=episode)
        assert len(traj) == 20 and traj.truncated
    assert len(agent.dynamics) > 0 and len(agent.value) > 0
    assert torch.isfinite(agent.value.targets).all()
    traj = rollout(env, greedy(agent), obs_to_state=to_state)
    assert traj.states.shape == (21, 2) and np.isfinite(traj.episode_return)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: str(t).removeprefix("torch."))
def test_runs_in_every_dtype_and_device(dtype, device, tmp_path):
    """observe / sweep / act / save / load keep the dtype and the device, and the same
    transitions give the float64 agent's support sets and, to the dtype's accuracy, its
    targets."""
    agent = pendulum_agent(0, background=False, value_points=30, dtype=dtype, device=device)
    ref = pendulum_agent(0, background=False, value_points=30)  # float64 on the CPU
    assert agent.value.inputs.dtype == dtype and agent.value.inputs.device.type == device
    for s, a, s1 in zip(*_transitions(seed=1, steps=15)):
        for ag in (agent, ref):
            ag.observe(s, a, s1)
    assert agent.value.targets.dtype == dtype and agent.dynamics.targets.device.type == device
    assert len(agent.value) == len(ref.value) and len(agent.dynamics) == len(ref.dynamics)
    scale = ref.value.targets.abs().max()
    err = (agent.value.targets.double().cpu() - ref.value.targets).abs().max()
    assert err <= (1e-3 if dtype == torch.float32 else 1e-9) * scale
    a = agent.act(np.array([0.3, -0.2]), explore=False)
    assert a.shape == (1,) and abs(a[0]) <= 5.0
    assert a.dtype == np.dtype(str(dtype).removeprefix("torch."))  # the agent's own dtype
    path = tmp_path / "a.pt"
    agent.save(path)
    loaded = OnlineValueIteration.load(path, device=device)
    assert loaded.dtype == dtype and loaded.device.type == device
    assert torch.equal(loaded.value.targets, agent.value.targets)


def _transitions(seed: int, steps: int):
    env = PaperPendulum()
    rng = np.random.default_rng(seed)
    traj = rollout(env, lambda s: rng.uniform(-5.0, 5.0, 1), max_steps=steps, seed=seed)
    return traj.states[:-1], traj.actions, traj.states[1:]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_numpy_inputs_take_the_fast_check_and_match_the_general_path(dtype):
    """act's and observe's numpy vectors are checked in numpy (no tensor op); the result is the
    general path's, the clamp within the tolerance included, and bad values name the argument."""
    from torchgpvi.errors import InputValidationError
    from torchgpvi.presets import pendulum_agent

    agent = pendulum_agent(0, background=False, value_points=5, n_actions=5, dtype=dtype)
    s = np.array([3.5, -1.25])  # an angle beyond pi: wrapped
    a = np.array([5.0 + 1e-12])  # within the tolerance: clamped to the bound
    for fast, general in ((s, s.tolist()), (s.astype(np.float32), s.astype(np.float32).tolist())):
        t_fast, t_gen = agent._state(fast, "state"), agent._state(general, "state")
        assert t_fast.dtype == dtype and torch.equal(t_fast, t_gen)
    t_fast, t_gen = agent._action(a), agent._action(a.tolist())
    assert t_fast.dtype == dtype and torch.equal(t_fast, t_gen) and float(t_fast) == 5.0
    with pytest.raises(InputValidationError, match="^state: contains NaN"):
        agent.act(np.array([np.nan, 0.0]))
    with pytest.raises(InputValidationError, match="^action: .* outside the bounds"):
        agent.observe(s, np.array([5.1]), s)
    with pytest.raises(InputValidationError, match="^action: contains NaN"):
        agent.observe(s, np.array([np.inf]), s)
    with pytest.raises(InputValidationError, match="^next_state: expected shape"):
        agent.observe(s, a, np.zeros(3))  # the wrong shape goes the general way
    assert agent.num_steps == 0
