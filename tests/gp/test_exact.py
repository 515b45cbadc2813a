"""GaussianProcess: predictions, fitting, caching, incremental factors, validation."""

from __future__ import annotations

import math

import pytest
import torch

from tests.gp.test_moments import naive_posterior, random_gp
from torchgpvi import settings
from torchgpvi.errors import NumericalWarning
from torchgpvi.gp import GaussianProcess


def test_predict_matches_gpytorch_posterior(gen):
    gp = random_gp(gen, 3, 2, n=40)
    xq = torch.randn(9, 3, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        m, v = gp.predict(xq)
        post = gp.model(xq.expand(2, 9, 3))
        _, vn = gp.predict(xq, include_noise=True)
    assert torch.allclose(m, post.mean.T, atol=1e-10)
    assert torch.allclose(v, post.variance.T, atol=1e-10)
    assert torch.allclose(vn - v, gp.likelihood.noise.reshape(1, 2).expand(9, 2), atol=1e-14)


def test_single_output_shapes(gen):
    gp = random_gp(gen, 2, 1, n=10)
    m, v = gp.predict(torch.zeros(4, 3, 2, dtype=torch.float64))
    assert m.shape == v.shape == (4, 3)
    e = gp.expected_mean(
        torch.zeros(5, 2, dtype=torch.float64), torch.ones(5, 2, dtype=torch.float64)
    )
    assert e.shape == (5,)


def test_fit_recovers_known_hyperparameters():
    """Data drawn from a 2-output GP with known hyperparameters, n = 300.

    Tolerances: the estimate itself scatters with the sample; over data seeds 0-4 this fit's
    largest relative error was 32 % for the lengthscales and 24 % for the noise variances, so we
    allow 40 % and 35 %. (The data-driven starting values are 1.7 and 1 % of the signal variance,
    errors of 40-190 %, so the test still needs the optimiser to work.)
    """
    g = torch.Generator().manual_seed(7)
    n, d = 300, 2
    X = torch.rand(n, d, generator=g, dtype=torch.float64) * 6 - 3
    true_ls = torch.tensor([[0.6, 1.5], [1.2, 0.8]], dtype=torch.float64)
    true_sf2 = torch.tensor([1.0, 2.0], dtype=torch.float64)
    true_noise = torch.tensor([0.01, 0.04], dtype=torch.float64)
    Y = torch.empty(n, 2, dtype=torch.float64)
    for j in range(2):
        diff = (X.unsqueeze(1) - X.unsqueeze(0)) / true_ls[j]
        K = true_sf2[j] * torch.exp(-0.5 * diff.square().sum(-1)) + true_noise[j] * torch.eye(n)
        Lc = torch.linalg.cholesky(K)
        Y[:, j] = Lc @ torch.randn(n, generator=g, dtype=torch.float64)
    gp = GaussianProcess(X, Y)
    losses = gp.fit(steps=250, lr=0.05)
    assert losses[-1] < losses[0]
    h = gp.hyperparameters()
    assert torch.allclose(h.lengthscale, true_ls, rtol=0.40), h.lengthscale
    assert torch.allclose(h.noise, true_noise, rtol=0.35), h.noise


def test_cache_follows_hyperparameter_changes_and_data(gen):
    gp = random_gp(gen, 2, 1, n=20)
    xq = torch.randn(5, 2, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        m1, _ = gp.predict(xq)
        gp.set_hyperparameters(lengthscale=0.3)
        m2, _ = gp.predict(xq)
        assert not torch.allclose(m1, m2)
        assert torch.allclose(m2, naive_posterior(gp, xq)[0][:, 0], atol=1e-10)
        # load_state_dict of the old values brings the old predictions back
        sd = {k: v.clone() for k, v in gp.state_dict().items()}
        gp.set_hyperparameters(lengthscale=2.0)
        gp.load_state_dict(sd)
        assert torch.allclose(gp.predict(xq)[0], m2, atol=1e-12)
        y = gp.train_y.clone() + 1.0
        gp.set_train_data(gp.train_x, y)
        assert torch.allclose(gp.predict(xq)[0], naive_posterior(gp, xq)[0][:, 0], atol=1e-10)


def test_append_and_set_targets_equal_full_recomputation(gen):
    gp = random_gp(gen, 2, 2, n=30, periodic=(0,))
    xq = torch.randn(7, 2, generator=gen, dtype=torch.float64)
    gp.predict(xq)  # build the cache
    for _ in range(5):
        xn = torch.randn(3, 2, generator=gen, dtype=torch.float64)
        yn = torch.randn(3, 2, generator=gen, dtype=torch.float64)
        gp.append_data(xn, yn)
    gp.set_targets(gp.train_y + 0.1 * torch.randn(45, 2, generator=gen, dtype=torch.float64))
    with torch.no_grad():
        L_inc = gp._state().L.clone()
        m_inc, v_inc = gp.predict(xq)
        gp.refresh()
        L_full = gp._state().L
        m_full, v_full = gp.predict(xq)
    assert gp.num_data == 45
    assert torch.allclose(L_inc, L_full, atol=1e-8)
    assert torch.allclose(m_inc, m_full, atol=1e-8) and torch.allclose(v_inc, v_full, atol=1e-8)
    assert torch.allclose(m_full, naive_posterior(gp, xq)[0], atol=1e-8)


def test_jitter_escalation_warns_instead_of_crashing():
    x = torch.zeros(5, 1, dtype=torch.float64)  # five identical inputs
    gp = GaussianProcess(x, torch.zeros(5), noise_floor=1e-12)
    gp.set_hyperparameters(noise=1e-12 * (1 + 1e-6))
    # make the matrix exactly singular in float64: outputscale large against the noise
    gp.set_hyperparameters(outputscale=1e6)
    with settings.cholesky_jitter(initial=1e-12, scale=10, max_tries=10):
        with pytest.warns(NumericalWarning, match="jitter"):
            m, _ = gp.predict(torch.zeros(1, 1, dtype=torch.float64))
    assert torch.isfinite(m).all()


def test_empty_gp_predicts_the_prior():
    gp = GaussianProcess(
        torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, 2, dtype=torch.float64)
    )
    gp.set_hyperparameters(outputscale=torch.tensor([2.0, 3.0]))
    m, v = gp.predict(torch.ones(4, 2, dtype=torch.float64))
    assert torch.all(m == 0) and torch.allclose(v, torch.tensor([2.0, 3.0]).expand(4, 2).double())
    em = gp.expected_mean(
        torch.ones(4, 2, dtype=torch.float64), torch.ones(4, 2, dtype=torch.float64)
    )
    assert torch.all(em == 0)
    with pytest.raises(ValueError, match="train_x"):
        gp.fit(steps=1)
    gp.append_data(torch.ones(1, 2, dtype=torch.float64), torch.ones(1, 2, dtype=torch.float64))
    assert gp.num_data == 1 and torch.isfinite(gp.predict(torch.ones(1, 2))[0]).all()


def test_periodic_kernel_is_periodic(gen):
    gp = random_gp(gen, 2, 1, n=30, periodic=(0,))
    a = torch.tensor([[math.pi - 1e-9, 0.3], [-math.pi, 0.3]], dtype=torch.float64)
    b = torch.tensor([[0.5 + 2 * math.pi, 0.3], [0.5, 0.3]], dtype=torch.float64)
    with torch.no_grad():
        ma, va = gp.predict(a)
        mb, vb = gp.predict(b)
    assert torch.allclose(ma[0], ma[1], atol=1e-8) and torch.allclose(va[0], va[1], atol=1e-8)
    assert torch.allclose(mb[0], mb[1], atol=1e-8)
    assert gp.hyperparameters().lengthscale[0, 0] <= math.pi / 4 + 1e-9


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"train_x": torch.zeros(3), "train_y": torch.zeros(3)}, "train_x"),
        ({"train_x": torch.zeros(3, 2), "train_y": torch.zeros(4)}, "train_y"),
        ({"train_x": torch.tensor([[float("nan"), 0.0]]), "train_y": torch.zeros(1)}, "train_x"),
        ({"train_x": torch.zeros(1, 2), "train_y": torch.tensor([float("inf")])}, "train_y"),
    ],
)
def test_bad_construction_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianProcess(**kwargs)


def test_bad_queries_are_rejected_and_leave_the_model_unchanged(gen):
    gp = random_gp(gen, 2, 1, n=10)
    before = {k: v.clone() for k, v in gp.state_dict().items()}
    x0 = gp.train_x.clone()
    for bad, name in [
        (torch.zeros(3, 3, dtype=torch.float64), "x"),
        (torch.tensor([[0.0, float("nan")]], dtype=torch.float64), "x"),
    ]:
        with pytest.raises(ValueError, match=name):
            gp.predict(bad)
    with pytest.raises(ValueError, match="var"):
        gp.expected_mean(torch.zeros(2, 2), -torch.ones(2, 2))
    with pytest.raises(ValueError, match="var"):
        gp.expected_mean(torch.zeros(2, 2), torch.ones(3, 2))
    with pytest.raises(ValueError, match="y_new"):
        gp.append_data(torch.zeros(1, 2), torch.zeros(2))
    assert gp.num_data == 10 and torch.equal(gp.train_x, x0)
    for k, v in gp.state_dict().items():
        assert torch.equal(v, before[k])


def test_fit_does_not_leave_stale_predictions(gen):
    X = torch.rand(30, 1, generator=gen, dtype=torch.float64) * 6 - 3
    gp = GaussianProcess(X, torch.sin(X[:, 0]))
    xq = torch.linspace(-3, 3, 11, dtype=torch.float64).unsqueeze(-1)
    with torch.no_grad():
        before = gp.predict(xq)[0]
    gp.fit(steps=50, lr=0.1)
    with torch.no_grad():
        after = gp.predict(xq)[0]
        assert not torch.allclose(before, after)
        assert torch.allclose(after, naive_posterior(gp, xq)[0][:, 0], atol=1e-10)
        assert (after - torch.sin(xq[:, 0])).abs().max() < 0.05


def test_batched_outputs_equal_independent_gps(gen):
    """The batched MLL is the sum of the per-output MLLs (no term counted once per batch
    element too many, cf. BoTorch issue 1259), and predictions match separate GPs."""
    X = torch.rand(25, 2, generator=gen, dtype=torch.float64)
    Y = torch.randn(25, 2, generator=gen, dtype=torch.float64)
    both = GaussianProcess(X, Y)
    both.set_hyperparameters(
        lengthscale=torch.tensor([[0.3, 0.7], [1.1, 0.4]]),
        outputscale=torch.tensor([1.0, 2.0]),
        noise=torch.tensor([0.01, 0.1]),
    )
    h = both.hyperparameters()
    xq = torch.rand(5, 2, generator=gen, dtype=torch.float64)
    total = 0.0
    for j in range(2):
        one = GaussianProcess(X, Y[:, j])
        one.set_hyperparameters(h.lengthscale[j], h.outputscale[j], h.noise[j])
        total += float(one.mll())
        assert torch.allclose(one.predict(xq)[0], both.predict(xq)[0][:, j], atol=1e-12)
    assert abs(float(both.mll()) - total) < 1e-10


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_drop_first_equals_a_fresh_factorisation(gen, periodic):
    gp = random_gp(gen, 3, 2, n=40, periodic=periodic)
    xq = torch.rand(20, 3, generator=gen, dtype=torch.float64) * 4 - 2
    with torch.no_grad():
        gp.predict(xq)  # cache warm
    key_before = gp._cache.generation
    gp.drop_first(5)
    assert gp.num_data == 35 and gp._cache is not None and gp._cache.generation != key_before
    with torch.no_grad():
        m, v = gp.predict(xq)
    m_ref, v_ref = naive_posterior(gp, xq)
    assert torch.allclose(m, m_ref, atol=1e-9) and torch.allclose(v, v_ref, atol=1e-9)
    gp.refresh()
    with torch.no_grad():
        m2, v2 = gp.predict(xq)
    assert torch.allclose(m, m2, atol=1e-9) and torch.allclose(v, v2, atol=1e-9)
    gp.drop_first(0)
    assert gp.num_data == 35
    with pytest.raises(ValueError, match="r"):
        gp.drop_first(36)
    gp.drop_first(35)
    assert gp.num_data == 0 and torch.all(gp.predict(xq)[0] == 0)
