"""Tests of the DP baseline (optimal policy on the true, noise-free model)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import torchgpvi.envs  # noqa: F401  (registers the ids)
from torchgpvi.baselines import dp
from torchgpvi.baselines.dp import DPPolicy, StateGrid, solve_dp
from torchgpvi.envs import Blimp, PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM, evaluate_blimp, evaluate_pendulum


# --------------------------------------------------------------------------- grid interpolation
def test_bilinear_interpolation_is_exact_for_bilinear_functions() -> None:
    grid = StateGrid(lows=(-1.0, 2.0), highs=(3.0, 5.0), shape=(9, 7))
    pts = grid.points()
    table = (1.0 + 2.0 * pts[:, 0] - 0.5 * pts[:, 1] + 0.3 * pts[:, 0] * pts[:, 1]).reshape(9, 7)
    rng = np.random.default_rng(0)
    x = np.stack([rng.uniform(-1, 3, 100), rng.uniform(2, 5, 100)], axis=-1)
    want = 1.0 + 2.0 * x[:, 0] - 0.5 * x[:, 1] + 0.3 * x[:, 0] * x[:, 1]
    np.testing.assert_allclose(grid.interpolate(table, x), want, atol=1e-12)
    # Outside the box the value is held constant at the boundary.
    np.testing.assert_allclose(grid.interpolate(table, np.array([[10.0, 2.0]])), table[-1, 0])


def test_periodic_axis_wraps() -> None:
    grid = StateGrid(
        lows=(-math.pi, 0.0), highs=(math.pi, 1.0), shape=(8, 2), periodic=(True, False)
    )
    assert grid.axis(0)[-1] < math.pi  # no duplicated end point
    table = np.zeros((8, 2))
    table[0] = 1.0  # value 1 at phi = -pi, 0 elsewhere
    h = grid.spacing(0)
    mid = np.array([[math.pi - h / 2, 0.5], [-math.pi + 2 * math.pi, 0.0], [-math.pi - h / 4, 1.0]])
    np.testing.assert_allclose(grid.interpolate(table, mid), [0.5, 1.0, 0.75])


def test_uncached_transitions_match_cached(monkeypatch: pytest.MonkeyPatch) -> None:
    env = PaperPendulum()
    cached = solve_dp(env, grid_shape=(21, 21), n_actions=5, horizon=10)
    monkeypatch.setattr(dp, "_CACHE_LIMIT", 0)
    uncached = solve_dp(env, grid_shape=(21, 21), n_actions=5, horizon=10)
    np.testing.assert_allclose(uncached.tables, cached.tables, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------------ pendulum
def test_coarse_grid_swings_up_near_the_optimum() -> None:
    policy = solve_dp(PaperPendulum(), grid_shape=(51, 51), n_actions=11)
    res = evaluate_pendulum(policy)
    assert res.error == pytest.approx(112.0, rel=0.05)
    assert abs(res.final_state[0]) < 0.2
    assert np.all(np.abs(res.states[-10:, 0]) < 0.2)  # and it stays up


def test_default_grid_is_within_one_percent_of_the_optimum() -> None:
    policy = solve_dp(PaperPendulum())
    assert policy.horizon == 50 and policy.gamma == 1.0 and policy.objective == "criterion"
    assert policy.info.seconds < 60.0
    res = evaluate_pendulum(policy)
    assert res.error == pytest.approx(PENDULUM_OPTIMUM, rel=0.01)
    assert res.error >= PENDULUM_OPTIMUM - 0.01  # a real run cannot beat the optimum
    # The DP's own prediction of the cost agrees with the evaluated run.
    assert float(policy.cost_to_go(np.array([-math.pi, 0.0]))) == pytest.approx(res.error, rel=0.01)
    # Bang-bang swing-up: full torque first.
    assert np.all(np.abs(res.actions[:5, 0]) == 5.0)


def test_wrapped_env_and_time_counter() -> None:
    policy = solve_dp(gym.make("torchgpvi/PaperPendulum-v0"), grid_shape=(31, 31), n_actions=5)
    assert isinstance(policy, DPPolicy)
    s = np.array([-math.pi, 0.0])
    policy.reset()
    a0 = policy(s)
    assert a0.shape == (1,) and policy.t == 1
    np.testing.assert_array_equal(a0, policy.action(s, t=0))
    policy.reset()
    assert policy.t == 0
    # Batched, stateless use.
    batch = np.tile(s, (3, 4, 1))
    assert policy.action(batch, t=5).shape == (3, 4, 1)
    # Past the horizon it acts as a receding-horizon controller.
    np.testing.assert_array_equal(policy.action(s, t=49), policy.action(s, t=200))


def test_discounted_problem_converges_and_swings_up() -> None:
    policy = solve_dp(PaperPendulum(), gamma=0.97, grid_shape=(51, 51), n_actions=11)
    assert policy.horizon is None and policy.objective == "reward"
    assert policy.info.converged
    assert policy.tables.shape == (1, 51, 51)
    res = evaluate_pendulum(policy)
    assert abs(res.final_state[0]) < 0.2
    # It optimises another objective, so it scores worse on the criterion than the optimum.
    assert PENDULUM_OPTIMUM < res.error < 1.1 * PENDULUM_OPTIMUM


def test_invalid_arguments() -> None:
    with pytest.raises(InputValidationError, match="env"):
        solve_dp(gym.make("Pendulum-v1"))
    with pytest.raises(InputValidationError, match="gamma"):
        solve_dp(PaperPendulum(), gamma=1.0)
    with pytest.raises(InputValidationError, match="extra_mass"):
        solve_dp(PaperPendulum(), extra_mass=0.01)
    with pytest.raises(InputValidationError, match="objective"):
        solve_dp(PaperPendulum(), objective="fast")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------- blimp
@pytest.mark.parametrize("start_h", [0.2, 1.0, 4.5])
def test_blimp_dp_holds_two_metres(start_h: float) -> None:
    policy = _blimp_policy()
    res = evaluate_blimp(policy, steps=120, start_h=start_h)  # 60 s
    assert res.error < 0.05
    assert abs(res.final_state[0]) < 0.05


def test_blimp_dp_with_the_changed_mass() -> None:
    policy = solve_dp(Blimp(), gamma=0.97, grid_shape=(51, 51), extra_mass=0.010)
    heavy = Blimp(mass_change=0.010, mass_change_time=0.0)
    assert evaluate_blimp(policy, heavy, steps=120).error < 0.05


_BLIMP_CACHE: list[DPPolicy] = []


def _blimp_policy() -> DPPolicy:
    if not _BLIMP_CACHE:
        _BLIMP_CACHE.append(solve_dp(Blimp(), gamma=0.97, grid_shape=(51, 51)))
    return _BLIMP_CACHE[0]


# ---------------------------------------------------------------------------------------- slow
@pytest.mark.slow
def test_default_grid_matches_an_independent_fine_solution() -> None:
    env = PaperPendulum()
    default = evaluate_pendulum(solve_dp(env)).error
    fine_run = evaluate_pendulum(solve_dp(env, grid_shape=(401, 401), n_actions=41))
    optimum = fine_run.error
    scipy_optimize = pytest.importorskip("scipy.optimize")
    import torch

    from torchgpvi.envs import pendulum_step

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        a = torch.tensor(x, requires_grad=True)
        s = torch.tensor([-math.pi, 0.0], dtype=torch.float64)
        c = s[0] ** 2
        for t in range(49):
            s = pendulum_step(s, a[t], env.params)
            c = c + s[0] ** 2
        c.backward()
        return float(c.detach()), a.grad.numpy().copy()

    refined = scipy_optimize.minimize(
        fun, fine_run.actions[:49, 0], jac=True, method="L-BFGS-B", bounds=[(-5.0, 5.0)] * 49
    )
    optimum = min(optimum, float(refined.fun))
    assert default == pytest.approx(optimum, rel=0.01)
    assert optimum == pytest.approx(PENDULUM_OPTIMUM, rel=1e-3)
