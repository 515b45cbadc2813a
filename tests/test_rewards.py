"""Tests of torchgpvi.rewards: closed-form expectations against Monte Carlo, shapes, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.rewards import QuadraticReward, Reward, SaturatingReward
from torchgpvi.testing import DTYPES, devices, tolerances
from torchgpvi.utils import wrap_angle

REWARDS = [QuadraticReward, SaturatingReward]
N_MC = 100_000
DT = torch.float64


def _random_problem(
    d: int, full_w: bool, full_var: bool, batch: tuple[int, ...], gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random weights, target, mean and (diagonal or full) covariance."""
    if full_w:
        a = torch.randn(d, d, generator=gen, dtype=DT)
        weights = a @ a.mT / d + 0.1 * torch.eye(d, dtype=DT)
    else:
        weights = torch.rand(d, generator=gen, dtype=DT) * 2.0 + 0.05
    target = torch.randn(d, generator=gen, dtype=DT)
    mu = target + torch.randn(*batch, d, generator=gen, dtype=DT)
    if full_var:
        a = torch.randn(*batch, d, d, generator=gen, dtype=DT)
        var = 0.5 * a @ a.mT / d + 0.05 * torch.eye(d, dtype=DT)
    else:
        var = torch.rand(*batch, d, generator=gen, dtype=DT) + 0.05
    return weights, target, mu, var


def _samples(
    mu: torch.Tensor, var: torch.Tensor, full_var: bool, n: int, gen: torch.Generator
) -> torch.Tensor:
    """``n x ... x d`` samples of ``N(mu, var)``."""
    eps = torch.randn(n, *mu.shape, generator=gen, dtype=mu.dtype)
    if full_var:
        chol = torch.linalg.cholesky(var)
        return mu + (chol @ eps.unsqueeze(-1)).squeeze(-1)
    return mu + eps * var.sqrt()


def _mc(reward: Reward, samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Monte Carlo mean and standard error over the leading sample dimension."""
    r = reward(samples)
    return r.mean(0), r.std(0) / math.sqrt(r.shape[0])


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("d", [1, 2, 3, 4])
@pytest.mark.parametrize("full_w", [False, True])
@pytest.mark.parametrize("full_var", [False, True])
def test_expected_matches_monte_carlo(
    cls: type[Reward], d: int, full_w: bool, full_var: bool
) -> None:
    gen = torch.Generator().manual_seed(1000 * d + 10 * full_w + full_var)
    weights, target, mu, var = _random_problem(d, full_w, full_var, (3,), gen)
    reward = cls(weights, target)
    closed = reward.expected(mu, var)
    assert closed.shape == (3,)
    mean, se = _mc(reward, _samples(mu, var, full_var, N_MC, gen))
    assert torch.all((closed - mean).abs() <= 4 * se + 1e-12), (closed, mean, se)


@pytest.mark.parametrize("cls", REWARDS)
def test_expected_matches_monte_carlo_batched(cls: type[Reward]) -> None:
    gen = torch.Generator().manual_seed(7)
    weights, target, mu, var = _random_problem(2, True, False, (2, 3), gen)
    reward = cls(weights, target)
    closed = reward.expected(mu, var)
    assert closed.shape == (2, 3)
    mean, se = _mc(reward, _samples(mu, var, False, N_MC, gen))
    assert torch.all((closed - mean).abs() <= 4 * se)


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_var", [False, True])
def test_broadcasting_over_batch_dims(cls: type[Reward], full_var: bool) -> None:
    gen = torch.Generator().manual_seed(3)
    weights, target, mu, _ = _random_problem(3, True, full_var, (4, 1), gen)
    _, _, _, var = _random_problem(3, True, full_var, (1, 5), gen)
    reward = cls(weights, target)
    out = reward.expected(mu, var)
    assert out.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            torch.testing.assert_close(out[i, j], reward.expected(mu[i, 0], var[0, j]))


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_var", [False, True])
def test_diagonal_and_matrix_weights_agree(cls: type[Reward], full_var: bool) -> None:
    gen = torch.Generator().manual_seed(11)
    weights, target, mu, var = _random_problem(3, False, full_var, (6,), gen)
    diag = cls(weights, target)
    mat = cls(torch.diag(weights), target)
    torch.testing.assert_close(diag.expected(mu, var), mat.expected(mu, var))
    torch.testing.assert_close(diag(mu), mat(mu))
    torch.testing.assert_close(diag.weight_matrix, mat.weight_matrix)


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_w", [False, True])
def test_diagonal_and_full_covariance_agree(cls: type[Reward], full_w: bool) -> None:
    gen = torch.Generator().manual_seed(12)
    weights, target, mu, var = _random_problem(3, full_w, False, (6,), gen)
    reward = cls(weights, target)
    torch.testing.assert_close(reward.expected(mu, var), reward.expected(mu, torch.diag_embed(var)))


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_w", [False, True])
@pytest.mark.parametrize("full_var", [False, True])
def test_reduces_to_reward_as_var_vanishes(cls: type[Reward], full_w: bool, full_var: bool) -> None:
    gen = torch.Generator().manual_seed(5)
    weights, target, mu, var = _random_problem(2, full_w, full_var, (5,), gen)
    reward = cls(weights, target, periodic=(1,))
    torch.testing.assert_close(reward.expected(mu, 0.0 * var), reward(mu))
    torch.testing.assert_close(reward.expected(mu, 1e-10 * var), reward(mu), rtol=1e-8, atol=1e-8)


def test_quadratic_forward_formula_and_alias() -> None:
    w = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=DT)
    t = torch.tensor([0.5, -1.0], dtype=DT)
    s = torch.tensor([[1.0, 2.0], [0.5, -1.0]], dtype=DT)
    reward = QuadraticReward(w, t)
    diff = s - t
    expected = -torch.einsum("ni,ij,nj->n", diff, w, diff)
    torch.testing.assert_close(reward(s), expected)
    torch.testing.assert_close(reward.reward(s), expected)
    assert reward(s)[1] == 0.0
    sat = SaturatingReward(w, t)
    torch.testing.assert_close(sat(s), torch.exp(0.5 * expected))


def test_paper_rewards() -> None:
    # Pendulum: R = -s^2 with a periodic angle; blimp: R = -d^2 (velocity unweighted).
    pendulum = QuadraticReward([1.0, 1.0], periodic=(0,))
    s = torch.tensor([[2 * math.pi + 0.1, 0.2], [0.1, 0.2]], dtype=DT)
    r = pendulum(s)
    torch.testing.assert_close(r[0], r[1])
    torch.testing.assert_close(r[1], torch.tensor(-(0.01 + 0.04), dtype=DT))
    blimp = QuadraticReward([1.0, 0.0])
    torch.testing.assert_close(blimp(torch.tensor([0.3, 5.0])), torch.tensor(-0.09))


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_var", [False, True])
def test_periodic_wrapped_mean_matches_wrapped_monte_carlo(
    cls: type[Reward], full_var: bool
) -> None:
    """Mean far from the wrap point, small variance: exact up to MC error."""
    gen = torch.Generator().manual_seed(21)
    target = torch.tensor([0.3, -0.2, 1.0], dtype=DT)
    weights = torch.tensor([1.5, 0.7, 2.0], dtype=DT)
    reward = cls(weights, target, periodic=(0, 2))
    offsets = torch.tensor(
        [[2 * math.pi + 0.5, 0.1, -4 * math.pi - 0.4], [-2 * math.pi - 1.0, -0.3, 0.2]], dtype=DT
    )
    mu = target + offsets
    var = torch.tensor([[0.04, 0.3, 0.02], [0.05, 0.1, 0.03]], dtype=DT)
    if full_var:
        var = torch.diag_embed(var)
        var[..., 0, 2] = var[..., 2, 0] = 0.01
    closed = reward.expected(mu, var)
    mean, se = _mc(reward, _samples(mu, var, full_var, N_MC, gen))
    assert torch.all((closed - mean).abs() <= 4 * se + 1e-12), (closed, mean, se)
    # Without the wrap the answer would be far off.
    unwrapped = cls(weights, target).expected(mu, var)
    assert torch.all((unwrapped - mean).abs() > 100 * se)


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("gap", [0.0, 0.05, 0.2])
def test_periodic_error_bound_near_wrap_point(cls: type[Reward], gap: float) -> None:
    """Mean ``gap`` short of the wrap point: pessimistic, within the documented bound."""
    gen = torch.Generator().manual_seed(int(100 * gap) + 3)
    w, sigma = 1.7, 0.1
    reward = cls([w], [0.4], periodic=(0,))
    mu = torch.tensor([[0.4 + math.pi - gap], [0.4 - math.pi + gap]], dtype=DT)
    var = torch.full_like(mu, sigma**2)
    closed = reward.expected(mu, var)
    mean, se = _mc(reward, _samples(mu, var, False, N_MC, gen))
    if cls is QuadraticReward:
        bound = w * (math.sqrt(8 * math.pi) * sigma + sigma**2 / 2)
    else:
        bound = math.sqrt(2 * w / (math.pi * math.e)) * sigma
    err = mean - closed
    assert torch.all(err >= -4 * se), "the closed form should not be optimistic"
    assert torch.all(err <= bound + 4 * se), (err, bound)
    if cls is QuadraticReward and gap == 0.0:
        # The bound is tight to first order when the Gaussian is centred on the wrap point.
        assert torch.all(err >= 0.9 * math.sqrt(8 * math.pi) * w * sigma)


@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_w", [False, True])
@pytest.mark.parametrize("full_var", [False, True])
def test_gradcheck(cls: type[Reward], full_w: bool, full_var: bool) -> None:
    gen = torch.Generator().manual_seed(8)
    weights, target, mu, var = _random_problem(3, full_w, full_var, (2,), gen)
    reward = cls(weights, target, periodic=(1,))
    mu = mu.clone().requires_grad_(True)
    var = var.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(reward.expected, (mu, var))
    assert torch.autograd.gradcheck(reward.forward, (mu,))


@pytest.mark.parametrize("cls", REWARDS)
def test_float32(cls: type[Reward]) -> None:
    gen = torch.Generator().manual_seed(9)
    weights, target, mu, var = _random_problem(2, True, False, (4,), gen)
    reward = cls(weights, target, periodic=(0,))
    ref = reward.expected(mu, var)
    # A float64 module follows its float32 inputs ...
    out = reward.expected(mu.float(), var.float())
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, ref.float(), rtol=1e-5, atol=1e-5)
    # ... and a module cast with .to() holds float32 buffers.
    reward32 = cls(weights, target, periodic=(0,)).to(torch.float32)
    assert reward32.weights.dtype == torch.float32 and reward32.target.dtype == torch.float32
    out32 = reward32.expected(mu.float(), torch.diag_embed(var.float()))
    assert out32.dtype == torch.float32
    torch.testing.assert_close(out32, ref.float(), rtol=1e-5, atol=1e-5)
    assert reward32(mu.float()).dtype == torch.float32
    assert cls([1.0], dtype=torch.float32).weights.dtype == torch.float32


def test_default_dtype_and_target() -> None:
    reward = SaturatingReward([1.0, 2.0])
    assert reward.weights.dtype == torch.float64
    torch.testing.assert_close(reward.target, torch.zeros(2, dtype=DT))
    assert reward.dim == 2 and reward.periodic == () and reward.diagonal
    assert QuadraticReward([1.0, 1.0, 1.0], periodic=(-1, 0)).periodic == (0, 2)


def test_array_like_inputs() -> None:
    reward = QuadraticReward([1.0, 2.0])
    torch.testing.assert_close(reward([1.0, 1.0]), torch.tensor(-3.0, dtype=DT))
    torch.testing.assert_close(
        reward.expected([0.0, 0.0], [1.0, 1.0]), torch.tensor(-3.0, dtype=DT)
    )


@pytest.mark.parametrize("cls", REWARDS)
def test_state_dict_roundtrip(cls: type[Reward]) -> None:
    gen = torch.Generator().manual_seed(13)
    w1, t1, mu, var = _random_problem(3, True, False, (4,), gen)
    w2, t2, _, _ = _random_problem(3, True, False, (4,), gen)
    a, b = cls(w1, t1, periodic=(0,)), cls(w2, t2, periodic=(0,))
    assert set(a.state_dict()) == {"weights", "target"}
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.expected(mu, var), a.expected(mu, var))
    torch.testing.assert_close(b.weights_sqrt, a.weights_sqrt)


def test_saturating_singular_weights() -> None:
    # A rank-one W (only one direction matters) needs no inverse.
    v = torch.tensor([1.0, -1.0], dtype=DT)
    reward = SaturatingReward(torch.outer(v, v))
    gen = torch.Generator().manual_seed(4)
    mu = torch.randn(3, 2, generator=gen, dtype=DT)
    var = torch.diag_embed(torch.rand(3, 2, generator=gen, dtype=DT) + 0.1)
    closed = reward.expected(mu, var)
    mean, se = _mc(reward, _samples(mu, var, True, N_MC, gen))
    assert torch.all((closed - mean).abs() <= 4 * se)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"weights": [1.0, -1.0]}, "weights"),
        ({"weights": [1.0, float("nan")]}, "weights"),
        ({"weights": []}, "weights"),
        ({"weights": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, "weights"),
        ({"weights": [[1.0, 0.5], [0.0, 1.0]]}, "weights"),
        ({"weights": [[1.0, 2.0], [2.0, 1.0]]}, "weights"),
        ({"weights": [[[1.0]]]}, "weights"),
        ({"weights": "abc"}, "weights"),
        ({"weights": [1.0, 1.0], "target": [0.0]}, "target"),
        ({"weights": [1.0, 1.0], "target": [0.0, float("inf")]}, "target"),
        ({"weights": [1.0, 1.0], "periodic": (2,)}, "periodic"),
        ({"weights": [1.0, 1.0], "periodic": (0, 0)}, "periodic"),
        ({"weights": [1.0, 1.0], "periodic": (0.5,)}, "periodic"),
        ({"weights": [1.0, 1.0], "periodic": 0}, "periodic"),
        ({"weights": [1.0, 1.0], "dtype": torch.int64}, "dtype"),
    ],
)
@pytest.mark.parametrize("cls", REWARDS)
def test_bad_construction(cls: type[Reward], kwargs: dict, name: str) -> None:
    with pytest.raises(InputValidationError, match=f"^{name}"):
        cls(**kwargs)
    with pytest.raises(ValueError):
        cls(**kwargs)


@pytest.mark.parametrize("cls", REWARDS)
def test_bad_call_arguments(cls: type[Reward]) -> None:
    reward = cls([1.0, 2.0])
    mu = torch.zeros(3, 2, dtype=DT)
    var = torch.ones(3, 2, dtype=DT)
    bad = [
        (lambda: reward(torch.zeros(3, 3)), "s"),
        (lambda: reward(torch.tensor(1.0)), "s"),
        (lambda: reward(torch.tensor([float("nan"), 0.0])), "s"),
        (lambda: reward.expected(torch.zeros(3, 1), var), "mu"),
        (lambda: reward.expected(torch.full((3, 2), float("inf")), var), "mu"),
        (lambda: reward.expected(mu, torch.ones(2)), "var"),
        (lambda: reward.expected(mu, torch.ones(3, 2, 3)), "var"),
        (lambda: reward.expected(mu, torch.ones(2, 2)), "var"),
        (lambda: reward.expected(mu, torch.ones(4, 2)), "var"),
        (lambda: reward.expected(mu, -var), "var"),
        (lambda: reward.expected(mu, var * float("nan")), "var"),
        (lambda: reward.expected(mu, -torch.eye(2).expand(3, 2, 2)), "var"),
    ]
    for fn, name in bad:
        with pytest.raises(InputValidationError, match=f"^{name}"):
            fn()


def test_saturating_rejects_indefinite_full_covariance() -> None:
    reward = SaturatingReward([1.0, 1.0])
    var = torch.tensor([[1.0, 3.0], [3.0, 1.0]], dtype=DT)
    with pytest.raises(InputValidationError, match="^var"):
        reward.expected(torch.zeros(2, dtype=DT), var)
    reward.validate_args = False
    assert torch.isnan(reward.expected(torch.zeros(2, dtype=DT), var))


def test_wrap_matches_utils() -> None:
    reward = QuadraticReward([1.0, 1.0, 1.0], periodic=(1,))
    x = torch.linspace(-10, 10, 21, dtype=DT).reshape(7, 3)
    y = reward.wrap(x)
    torch.testing.assert_close(y[:, 1], wrap_angle(x[:, 1]))
    torch.testing.assert_close(y[:, [0, 2]], x[:, [0, 2]])
    assert torch.equal(QuadraticReward([1.0]).wrap(x[:, :1]), x[:, :1])  # no angle: unchanged


def test_global_validation_switch() -> None:
    from torchgpvi import settings

    reward = QuadraticReward([1.0, 1.0])
    nan = torch.full((2,), float("nan"), dtype=DT)
    with settings.validate_inputs(False):
        assert torch.isnan(reward.expected(nan, torch.ones(2, dtype=DT)))
        with pytest.raises(InputValidationError, match="^var"):  # shapes are still checked
            reward.expected(nan, torch.ones(3, dtype=DT))
    with pytest.raises(InputValidationError, match="^mu"):
        reward.expected(nan, torch.ones(2, dtype=DT))


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: str(t).removeprefix("torch."))
@pytest.mark.parametrize("cls", REWARDS)
@pytest.mark.parametrize("full_var", [False, True])
def test_expected_matches_monte_carlo_in_every_dtype_and_device(
    cls: type[Reward], full_var: bool, dtype: torch.dtype, device: str
) -> None:
    """The closed form computed in ``dtype`` on ``device`` against float64 Monte Carlo."""
    gen = torch.Generator().manual_seed(77 + full_var)
    weights, target, mu, var = _random_problem(3, False, full_var, (4,), gen)
    mean, se = _mc(cls(weights, target), _samples(mu, var, full_var, N_MC, gen))
    reward = cls(weights, target, periodic=()).to(dtype=dtype, device=device)
    closed = reward.expected(mu.to(dtype=dtype, device=device), var.to(dtype=dtype, device=device))
    assert closed.dtype == dtype and closed.device.type == device
    tol = tolerances(dtype, loose=True)
    err = (closed.double().cpu() - mean).abs()
    assert torch.all(err <= 4 * se + tol.atol + tol.rtol * mean.abs()), (closed, mean, se)
