"""The env's reward learned by GP^r (torchgpvi.learned_reward): recovered, read by the one Q,
validated at the boundary, checkpointed, derived by from_env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import torchgpvi
from torchgpvi import OnlineValueIteration
from torchgpvi.errors import InputValidationError
from torchgpvi.rewards import QuadraticReward
from torchgpvi.wrappers import CosSinToAngle

BOX = dict(state_low=[-math.pi, -8.0], state_high=[math.pi, 8.0])


def pendulum_reward(s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Pendulum-v1's reward of ``(s, a)`` (``n x 2``, ``n x 1``): a known function of both."""
    th = (s[..., 0] + math.pi) % (2 * math.pi) - math.pi
    return -(th**2 + 0.1 * s[..., 1] ** 2 + 0.001 * a[..., 0] ** 2)


def agent(**kw: object) -> OnlineValueIteration:
    settings = dict(
        state_dim=2,
        action_low=[-2.0],
        action_high=[2.0],
        periodic=[0],
        seed=0,
        value_points=40,
        value_noise_fraction=0.24,
        nu_reward=0.3,
        capacity_reward=200,
        **BOX,
    )
    settings.update(kw)
    return OnlineValueIteration(None, **settings)


def feed(ag: OnlineValueIteration, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(n):
        s = rng.uniform([-math.pi, -8.0], [math.pi, 8.0])
        a = rng.uniform(-2.0, 2.0, 1)
        s1 = s + np.array([0.05 * s[1], -0.1 * math.sin(s[0]) + 0.05 * a[0]])
        ag.observe(s, a, s1, reward=float(pendulum_reward(s, a)))


def test_a_known_reward_is_recovered() -> None:
    ag = agent(sweeps=0, train_every=1000)
    assert ag.learns_reward and isinstance(ag.reward, torchgpvi.LearnedReward)
    feed(ag, 300)
    for _ in range(3):
        ag.train_hyperparameters()
    rng = np.random.default_rng(1)
    s = rng.uniform([-2.5, -6.0], [2.5, 6.0], size=(500, 2))  # inside the data
    a = rng.uniform(-2.0, 2.0, size=(500, 1))
    with torch.no_grad():
        r_hat = ag.reward(torch.as_tensor(s), torch.as_tensor(a)).numpy()
    truth = pendulum_reward(s, a)
    rmse = np.sqrt(np.mean((r_hat - truth) ** 2))
    assert rmse < 0.03 * (truth.max() - truth.min())  # 3 % of the range
    assert ag.reward.low == pytest.approx(min(ag.reward.low, truth.min()))
    assert "reward" in ag.hyper.trainers and ag.reward.model.n_trained >= 1


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "high", None, True, [1.0, 2.0]])
def test_a_bad_reward_is_refused_by_name_and_nothing_changes(bad: object) -> None:
    ag = agent()
    feed(ag, 5)
    before = {k: v.clone() for k, v in ag.state_dict().items() if isinstance(v, torch.Tensor)}
    extra = ag.reward.get_extra_state()
    steps, floor = ag.num_steps, ag.value.noise_floor
    with pytest.raises(InputValidationError, match="^reward:"):
        ag.observe([0.1, 0.2], [0.5], [0.11, 0.19], reward=bad)
    after = ag.state_dict()
    assert ag.num_steps == steps and ag.value.noise_floor == floor
    assert ag.reward.get_extra_state() == extra
    for k, v in before.items():
        assert torch.equal(v, after[k]), k


def test_q_is_r_hat_plus_gamma_expected_value_on_every_path() -> None:
    ag = agent()
    feed(ag, 60)
    qf = ag.q_function
    s = torch.tensor([0.4, -1.0], dtype=torch.float64)
    grid = ag.action_grid
    with torch.no_grad():
        mu, var = ag.next_state(s.unsqueeze(0), grid)
        r_hat = ag.reward(s.unsqueeze(0), grid)
        by_hand = r_hat + ag.config.gamma * qf.expected_value(mu, var)
        fast = qf.at_state(s, grid)
        general = qf(s.unsqueeze(0), grid)[0]
        backup = qf.backup(s.unsqueeze(0), grid).q[0]
    torch.testing.assert_close(fast, by_hand, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(general, by_hand, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(backup, by_hand, rtol=1e-9, atol=1e-9)
    # the closed-form path is untouched: no learned term
    closed = OnlineValueIteration(
        QuadraticReward([1.0, 0.1], periodic=[0]),
        state_dim=2,
        action_low=[-2.0],
        action_high=[2.0],
        periodic=[0],
    )
    assert not closed.learns_reward and closed.q_function.immediate(s, grid) is None


def test_the_sweep_follows_the_reward_with_a_kept_operator() -> None:
    ag = agent(sweeps=0)
    feed(ag, 40)
    qf = ag.q_function
    with torch.no_grad():
        for _ in range(3):
            qf.sweep(ag.action_grid, repeated=True)
        assert qf._op is not None  # W is kept
        feed(ag, 5, seed=7)  # GP^r moves (and GP^d)
        kept = qf.sweep(ag.action_grid, repeated=True).q
        fresh = qf.backup(ag.value.inputs, ag.action_grid).q
    torch.testing.assert_close(kept, fresh, rtol=1e-9, atol=1e-8)


def test_a_new_value_state_starts_at_the_observed_reward() -> None:
    ag = agent(sweeps=0, value_points=0, state_low=None, state_high=None)
    s, a, s1 = np.array([0.3, 0.5]), np.array([1.0]), np.array([0.32, 0.45])
    info = ag.observe(s, a, s1, reward=-2.5)
    assert info.added_value
    assert ag.value.targets[0, 0].item() == pytest.approx(-2.5)  # V(s1) = 0: empty before


def test_the_guard_and_the_value_noise_floor_follow_the_rewards() -> None:
    ag = agent(sweeps=0)
    assert ag.reward.bounds == (-math.inf, math.inf)
    ag.observe([0.1, 0.0], [0.0], [0.1, 0.0], reward=-1.0)
    ag.observe([2.0, 3.0], [1.0], [2.1, 3.0], reward=-11.0)
    gamma = ag.config.gamma
    assert ag.guard.low == pytest.approx(-11.0 / (1 - gamma))
    assert ag.guard.high == 0.0  # 0 is included: GP^r's prior mean far from its data
    floor = (0.24 * 10.0) ** 2
    assert ag.value.noise_floor == pytest.approx(floor)
    assert ag.config.value.noise_floor == pytest.approx(floor)
    assert float(ag.value.hyperparameters().noise[0]) >= floor
    ag.observe([0.5, 0.0], [0.0], [0.5, 0.0], reward=-10.5)  # inside the range: unchanged
    assert ag.value.noise_floor == pytest.approx(floor)


def test_a_checkpoint_keeps_the_learned_reward(tmp_path) -> None:
    ag = agent()
    feed(ag, 30)
    path = tmp_path / "learned.pt"
    ag.save(path)
    ck = torch.load(path, weights_only=True)
    assert ck["reward"] == {"type": "learned"}
    back = OnlineValueIteration.load(path)
    assert back.learns_reward and len(back.reward.model) == len(ag.reward.model)
    assert (back.reward.low, back.reward.high) == (ag.reward.low, ag.reward.high)
    assert (back.guard.low, back.guard.high) == (ag.guard.low, ag.guard.high)
    assert back.value.noise_floor == pytest.approx(ag.value.noise_floor)
    for x in ([0.2, 1.0], [-2.0, 4.0]):
        np.testing.assert_array_equal(back.act(x, explore=False), ag.act(x, explore=False))


def test_the_learner_process_refuses_a_learned_reward() -> None:
    with pytest.raises(InputValidationError, match="^background:"):
        agent(background=True)
    ag = agent()
    learner = ag.learner
    with pytest.raises(InputValidationError, match="^background:"):
        ag.start_learning()
    assert ag.learner is learner and not ag.learner.background


def test_a_closed_form_agent_ignores_a_given_reward() -> None:
    ag = OnlineValueIteration(
        QuadraticReward([1.0, 0.1], periodic=[0]),
        state_dim=2,
        action_low=[-2.0],
        action_high=[2.0],
        periodic=[0],
    )
    ag.observe([0.1, 0.0], [0.0], [0.1, 0.0], reward=float("nan"))  # not its business
    assert ag.num_steps == 1


def test_set_noise_floor_lifts_the_noise_and_bounds_training() -> None:
    gp = torchgpvi.OnlineGP(1, 1, nu=0.0, noise_floor=1e-6)
    x = torch.linspace(0, 1, 20, dtype=torch.float64).unsqueeze(-1)
    gp.add(x, torch.sin(6 * x))
    gp.set_noise_floor(0.5)
    assert float(gp.hyperparameters().noise[0]) >= 0.5
    gp.gp.fit(steps=30)
    assert float(gp.hyperparameters().noise[0]) >= 0.5
    with pytest.raises(InputValidationError, match="noise_floor"):
        gp.set_noise_floor(0.0)


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "MountainCarContinuous-v0"])
def test_from_env_learns_the_envs_reward_with_per_coordinate_scales(env_id: str) -> None:
    env = gym.make(env_id)
    if env_id == "Pendulum-v1":
        env = CosSinToAngle(env)
    ag = OnlineValueIteration.from_env(env, seed=0, value_points=30, capacity_value=60)
    assert ag.learns_reward
    low, high = env.observation_space.low.copy(), env.observation_space.high.copy()
    if env_id == "Pendulum-v1":
        low[0], high[0] = -math.pi, math.pi
    widths = np.concatenate([high - low, env.action_space.high - env.action_space.low])
    np.testing.assert_allclose(ag.config.dynamics.scales, widths)
    np.testing.assert_allclose(ag.config.reward_model.scales, widths)
    np.testing.assert_allclose(ag.config.value.scales, widths[: len(low)])
    # a move of 2 % of the narrowest coordinate is not new; 4 % is
    probe = OnlineValueIteration.from_env(env, seed=0, value_points=30, capacity_value=60)
    x0 = torch.as_tensor(np.concatenate([(low + high) / 2, [0.0]]))
    probe.dynamics.add(x0.unsqueeze(0), torch.zeros(1, len(low), dtype=torch.float64))
    for i in range(len(widths)):
        for frac, new in ((0.02, False), (0.04, True)):
            x = x0.clone()
            x[i] += frac * widths[i]
            assert probe.dynamics.is_new(x) is new, (i, frac)
    ag.learn(40)
    assert len(ag.reward.model) > 0 and ag.reward.low <= ag.reward.high
    assert ag.num_timesteps == 40


def test_a_rollout_hands_the_reward_to_a_learning_agent() -> None:
    from torchgpvi.rollout import rollout

    env = CosSinToAngle(gym.make("Pendulum-v1"))
    ag = OnlineValueIteration.from_env(env, seed=0, value_points=20, capacity_value=40)
    traj = rollout(env, lambda s: ag.act(s), learner=ag, max_steps=15, seed=3)
    assert ag.num_steps == 15
    assert ag.reward.low == pytest.approx(min(traj.rewards))
    assert ag.reward.high == pytest.approx(max(traj.rewards))


def test_optimism_reads_an_upper_confidence_bound_on_every_path() -> None:
    scales = [2 * math.pi, 16.0, 4.0]
    ag = agent(reward_optimism=2.0, reward_scales=scales, reward_lengthscale_fraction=0.1)
    feed(ag, 40)
    ag.train_hyperparameters()
    hi = torch.tensor([0.1 * w for w in scales], dtype=torch.float64)  # angle: < period / 4
    assert bool((ag.reward.model.hyperparameters().lengthscale[0] <= hi * (1 + 1e-6)).all())
    s = torch.tensor([0.4, -1.0], dtype=torch.float64)
    grid = ag.action_grid
    with torch.no_grad():
        x = torch.cat([s.expand(grid.shape[0], 2), grid], dim=-1)
        mean, var = ag.reward.model.predict(x)
        ucb = mean[:, 0] + 2.0 * var[:, 0].sqrt()
        torch.testing.assert_close(ag.reward(s.unsqueeze(0), grid), ucb)
        torch.testing.assert_close(ag.reward.at_state(s, grid), ucb, rtol=1e-9, atol=1e-9)
        q = ag.q_function.at_state(s, grid)
        mu, v = ag.next_state(s.unsqueeze(0), grid)
        by_hand = ucb + ag.config.gamma * ag.q_function.expected_value(mu, v)
    torch.testing.assert_close(q, by_hand, rtol=1e-9, atol=1e-9)
    # far from every observed (s, a) the bound is the prior's: 2 standard deviations above 0
    far = ag.reward(torch.tensor([[0.0, 30.0]], dtype=torch.float64), grid[:1])
    sf = ag.reward.model.hyperparameters().outputscale[0].sqrt()
    torch.testing.assert_close(far[0], 2.0 * sf, rtol=1e-3, atol=1e-6)
    with pytest.raises(InputValidationError, match="reward_lengthscale_fraction"):
        agent(reward_lengthscale_fraction=0.1)  # a fraction of no scales


def test_the_sweeps_kept_queries_equal_the_plain_prediction_as_both_sets_change() -> None:
    ag = agent(sweeps=1, value_points=30, capacity_value=34, capacity_reward=25, nu_value=0.05)
    grid = ag.action_grid
    for seed in range(4):  # GP^v and GP^r add, evict (budgets) and project (eq. 9) between reads
        feed(ag, 12, seed=seed)
        ag.observe([0.5, 0.5], [0.0], [0.52, 0.4], reward=-0.3 - 0.1 * seed)  # projected after 1
        with torch.no_grad():
            kept = ag.reward.on_support(ag.value, grid)
            plain = ag.reward(ag.value.inputs.unsqueeze(1), grid.unsqueeze(0))
        assert kept.shape == (len(ag.value), grid.shape[0])
        torch.testing.assert_close(kept, plain, rtol=1e-9, atol=1e-9)
    assert ag.reward.model.n_evicted > 0 and ag.value.n_evicted > 0
    assert ag.reward.model.n_projected > 0


@pytest.mark.slow
def test_the_learned_reward_learns_the_pendulum_as_well_as_the_closed_form() -> None:
    """Pendulum-v1, 2,000 steps, seed 0, from_env defaults: both swing up from all 10 random
    starts, and the learned reward's greedy return is within 5 % of the closed form's on
    average over the paired starts (measured: 1.8 %, ``docs/data/gym_curves_pendulum.json``;
    about 2 x 3 minutes)."""
    from torchgpvi.experiments.gym_curves import (
        PENDULUM_V1,
        PENDULUM_V1_CLOSED,
        reward_comparison,
        run_curve,
    )

    learned = {"seeds": {"0": run_curve(PENDULUM_V1, 0, steps=2000, eval_every=2000)}}
    closed = {"seeds": {"0": run_curve(PENDULUM_V1_CLOSED, 0, steps=2000, eval_every=2000)}}
    final = reward_comparison(learned, closed)[-1]
    assert final["steps"] == 2000
    assert abs(final["difference"]) <= 0.05 * abs(final["closed"])
    for run in (learned, closed):  # every start swung up (a start left down costs > -1000)
        assert min(run["seeds"]["0"]["episode_returns"][-1]) > -400.0


def test_the_rollout_learners_around_an_agent_pass_the_reward_on() -> None:
    from torchgpvi.change_detection import ChangeMonitor
    from torchgpvi.realtime import run_realtime
    from torchgpvi.rollout import rollout

    env = CosSinToAngle(gym.make("Pendulum-v1"))
    ag = OnlineValueIteration.from_env(env, seed=0, value_points=20, capacity_value=40)
    mon = ChangeMonitor(ag)
    assert mon.learns_reward
    traj = rollout(env, lambda s: ag.act(s), learner=mon, max_steps=8, seed=1)
    assert ag.num_steps == 8 and ag.reward.low == pytest.approx(min(traj.rewards))
    # the real-time loop with the in-process learner (the learner process refuses GP^r)
    ep = run_realtime(env, ag, 200.0, max_steps=6, seed=2, start_learner=False)
    assert ag.num_steps == 14 and len(ep.trajectory.rewards) == 6
    assert ag.reward.low <= min(ep.trajectory.rewards)


def test_learn_transition_without_the_reward_is_refused_before_anything_changes() -> None:
    ag = agent()
    feed(ag, 5)
    n_r, n_d, steps = len(ag.reward.model), len(ag.dynamics), ag.num_steps
    s, a, s1 = ag.check_transition([2.0, 3.0], [1.0], [2.1, 2.9])
    with pytest.raises(InputValidationError, match="^reward:"):
        ag.learn_transition(s, a, s1, sweeps=1, train=False)
    assert (len(ag.reward.model), len(ag.dynamics), ag.num_steps) == (n_r, n_d, steps)
