"""GaussianProcess: predictions, fitting, caching, incremental factors, events, validation."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from torchgpvi import settings
from torchgpvi.errors import InputValidationError, NumericalWarning
from torchgpvi.gp import Change, GaussianProcess
from torchgpvi.testing import DTYPES, devices, naive_posterior, random_gp, tolerances


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_predict_matches_gpytorch_posterior(gen, dtype, device):
    gp = random_gp(gen, 3, 2, n=40, dtype=dtype, device=device)
    xq = torch.randn(9, 3, generator=gen, dtype=dtype).to(device)
    with torch.no_grad():
        m, v = gp.predict(xq)
        post = gp.model(xq.expand(2, 9, 3))
        _, vn = gp.predict(xq, include_noise=True)
    assert m.dtype == dtype and m.device.type == device
    tol = tolerances(dtype, loose=True).as_kwargs()
    torch.testing.assert_close(m, post.mean.T, **tol)
    torch.testing.assert_close(v, post.variance.T, **tol)
    torch.testing.assert_close(vn - v, gp.likelihood.noise.reshape(1, 2).expand(9, 2), **tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_one_output_keeps_the_output_dimension(gen, dtype):
    gp = random_gp(gen, 2, 1, n=10, dtype=dtype)
    assert gp.targets.shape == (10, 1)
    m, v = gp.predict(torch.zeros(4, 3, 2, dtype=dtype))
    assert m.shape == v.shape == (4, 3, 1)
    e = gp.expected_mean(torch.zeros(5, 2, dtype=dtype), torch.ones(5, 2, dtype=dtype))
    assert e.shape == (5, 1)
    # an n vector is accepted as one output's targets
    gp.set_targets(torch.ones(10, dtype=dtype))
    assert gp.targets.shape == (10, 1) and torch.all(gp.targets == 1)
    other = GaussianProcess(torch.zeros(3, 2, dtype=dtype), torch.zeros(3, dtype=dtype))
    assert other.num_outputs == 1 and other.targets.shape == (3, 1)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_expected_kernel_and_solve_give_the_expected_mean(gen, dtype, device):
    """``W (K + sn2 I)^-1 y`` with the public ``expected_kernel`` and ``solve`` is the expected
    mean: what a spectral-radius diagnostic of the backup is built from."""
    gp = random_gp(gen, 2, 2, n=25, periodic=(0,), dtype=dtype, device=device)
    mu = torch.randn(6, 2, generator=gen, dtype=dtype).to(device)
    var = (0.1 * torch.rand(6, 2, generator=gen, dtype=dtype)).to(device)
    with torch.no_grad():
        W = gp.expected_kernel(mu, var)  # k x q x n
        assert W.shape == (2, 6, 25)
        alpha = gp.solve(gp.targets.T.unsqueeze(-1))  # k x n x 1
        em = torch.matmul(W, alpha).squeeze(-1).T  # q x k
        torch.testing.assert_close(em, gp.expected_mean(mu, var), **tolerances(dtype).as_kwargs())
        assert gp.expected_kernel(mu.reshape(2, 3, 2), var.reshape(2, 3, 2)).shape == (2, 2, 3, 25)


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
        assert torch.allclose(m2, naive_posterior(gp, xq)[0], atol=1e-10)
        # load_state_dict of the old values brings the old predictions back
        sd = {k: v.clone() for k, v in gp.state_dict().items()}
        gp.set_hyperparameters(lengthscale=2.0)
        gp.load_state_dict(sd)
        assert torch.allclose(gp.predict(xq)[0], m2, atol=1e-12)
        y = gp.targets.clone() + 1.0
        gp.set_train_data(gp.inputs, y)
        assert torch.allclose(gp.predict(xq)[0], naive_posterior(gp, xq)[0], atol=1e-10)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_append_and_set_targets_equal_full_recomputation(gen, dtype, device):
    gp = random_gp(gen, 2, 2, n=30, periodic=(0,), dtype=dtype, device=device)
    kw = {"generator": gen, "dtype": dtype}
    xq = torch.randn(7, 2, **kw).to(device)
    with torch.no_grad():  # (in grad mode with trainable hyperparameters nothing is cached)
        generation = gp.factor().generation  # build the cache
    for _ in range(5):
        gp.append_data(torch.randn(3, 2, **kw).to(device), torch.randn(3, 2, **kw).to(device))
    gp.set_targets(gp.targets + 0.1 * torch.randn(45, 2, **kw).to(device))
    tol = tolerances(dtype, loose=True).as_kwargs()
    with torch.no_grad():
        assert gp.factor().generation == generation  # extended, never refactorised
        L_inc = gp.factor().L.clone()
        m_inc, v_inc = gp.predict(xq)
        gp.refresh()
        L_full = gp.factor().L
        m_full, v_full = gp.predict(xq)
    assert gp.num_data == 45 and gp.factor().generation != generation
    torch.testing.assert_close(L_inc, L_full, **tol)
    torch.testing.assert_close(m_inc, m_full, **tol)
    torch.testing.assert_close(v_inc, v_full, **tol)
    torch.testing.assert_close(m_full, naive_posterior(gp, xq)[0], **tol)


def test_jitter_escalation_warns_instead_of_crashing():
    x = torch.zeros(5, 1, dtype=torch.float64)  # five identical inputs
    gp = GaussianProcess(x, torch.zeros(5, 1), noise_floor=1e-12)
    gp.set_hyperparameters(noise=1e-12 * (1 + 1e-6))
    # make the matrix exactly singular in float64: outputscale large against the noise
    gp.set_hyperparameters(outputscale=1e6)
    with settings.jitter_escalation(initial=1e-12, scale=10, max_tries=10):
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
    with pytest.raises(ValueError, match="inputs"):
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
        ({"inputs": torch.zeros(3), "targets": torch.zeros(3)}, "inputs"),
        ({"inputs": torch.zeros(3, 2), "targets": torch.zeros(4)}, "targets"),
        ({"inputs": torch.tensor([[float("nan"), 0.0]]), "targets": torch.zeros(1)}, "inputs"),
        ({"inputs": torch.zeros(1, 2), "targets": torch.tensor([float("inf")])}, "targets"),
    ],
)
def test_bad_construction_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianProcess(**kwargs)


def test_bad_queries_are_rejected_and_leave_the_model_unchanged(gen):
    gp = random_gp(gen, 2, 1, n=10)
    before = {k: v.clone() for k, v in gp.state_dict().items()}
    x0 = gp.inputs.clone()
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
    with pytest.raises(ValueError, match="targets"):
        gp.append_data(torch.zeros(1, 2), torch.zeros(2))
    assert gp.num_data == 10 and torch.equal(gp.inputs, x0)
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
        assert torch.allclose(after, naive_posterior(gp, xq)[0], atol=1e-10)
        assert (after[:, 0] - torch.sin(xq[:, 0])).abs().max() < 0.05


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
        assert torch.allclose(one.predict(xq)[0][:, 0], both.predict(xq)[0][:, j], atol=1e-12)
    assert abs(float(both.mll()) - total) < 1e-10


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_drop_first_equals_a_fresh_factorisation(gen, periodic):
    gp = random_gp(gen, 3, 2, n=40, periodic=periodic)
    xq = torch.rand(20, 3, generator=gen, dtype=torch.float64) * 4 - 2
    with torch.no_grad():
        gp.predict(xq)  # cache warm
    with torch.no_grad():
        generation = gp.factor().generation
    gp.drop_first(5)
    with torch.no_grad():
        assert gp.num_data == 35 and gp.factor().generation == generation  # from L alone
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


def test_every_change_is_announced_to_listeners(gen):
    gp = random_gp(gen, 2, 2, n=10)
    seen: list[Change] = []
    gp.add_listener(seen.append)
    x, y = torch.zeros(3, 2, dtype=torch.float64), torch.zeros(3, 2, dtype=torch.float64)
    gp.append_data(x, y)
    gp.drop_first(2)
    gp.drop_first(0)  # nothing changed, nothing said
    gp.set_targets(gp.targets + 1)
    gp.set_hyperparameters(lengthscale=0.5)
    gp.load_state_dict(gp.state_dict())
    gp.fit(steps=1)
    gp.set_train_data(x, y)
    gp.to(torch.float64)
    assert [(c.kind, c.count) for c in seen] == [
        ("append", 3),
        ("evict", 2),
        ("targets", 0),
        ("hyperparameters", 0),
        ("hyperparameters", 0),
        ("hyperparameters", 0),
        ("reset", 0),
        ("reset", 0),
    ]
    gp.remove_listener(seen.append)
    gp.append_data(x, y)
    assert len(seen) == 8


def test_bound_method_listeners_are_held_weakly(gen):
    gp = random_gp(gen, 2, 1, n=5)

    class Cache:
        n = 0

        def on_change(self, change: Change) -> None:
            Cache.n += 1

    cache = Cache()
    gp.add_listener(cache.on_change)
    gp.set_targets(gp.targets)
    assert Cache.n == 1 and len(gp._listeners()) == 1
    del cache
    gp.set_targets(gp.targets)
    assert Cache.n == 1 and len(gp._listeners()) == 0


def test_config_and_from_config_rebuild_the_same_gp(gen):
    gp = GaussianProcess(
        torch.zeros(0, 3, dtype=torch.float64),
        torch.zeros(0, 2, dtype=torch.float64),
        periodic=(1,),
        noise_floor=1e-5,
        lengthscale_bounds=(1e-3, 10.0),
    )
    X = torch.rand(8, 3, generator=gen, dtype=torch.float64)
    Y = torch.rand(8, 2, generator=gen, dtype=torch.float64)
    other = GaussianProcess.from_config(X, Y, gp.config)
    assert other.config == gp.config and other.periodic == (1,) and other.noise_floor == 1e-5
    twin = gp.spawn(X, Y)  # config and hyperparameters
    for a, b in zip(
        twin.hyperparameters().__dict__.values(), gp.hyperparameters().__dict__.values()
    ):
        assert torch.equal(a, b)


def test_fit_iter_is_fit_one_step_at_a_time(gen):
    """Consumed to the end, fit_iter computes exactly what fit does; between steps the GP
    predicts with the last step's hyperparameters (and the caches follow them); its arguments
    are checked at the call, before any step."""
    a = random_gp(gen, 2, 1, n=25)
    b = copy.deepcopy(a)
    ref = a.fit(steps=12, lr=0.05)
    xq = torch.randn(3, 2, generator=gen, dtype=torch.float64)
    losses = []
    for i, loss in enumerate(b.fit_iter(12, 0.05)):
        assert loss.shape == () and not loss.requires_grad
        losses.append(loss)
        if i == 5:  # a prediction between two steps: the current hyperparameters, no graph
            with torch.no_grad():
                m, _ = b.predict(xq)
            assert torch.allclose(m, naive_posterior(b, xq)[0], atol=1e-9)
    assert torch.stack(losses).tolist() == ref
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q) and p.requires_grad == q.requires_grad
    for bad, kw in (("steps", {"steps": -1}), ("lr", {"lr": 0.0})):
        with pytest.raises(InputValidationError, match=bad):
            b.fit_iter(**kw)
