"""Informative eviction: the leave-one-out score against brute force, removal of any points from
a GP and from the caches built on it, against fresh computations."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.gp import FixedQueries, OnlineGP
from torchgpvi.gp.eviction import least_informative, removal_scores
from torchgpvi.testing import DTYPES, devices, naive_posterior, random_gp, tolerances


def _brute_force(gp):
    """Remove each point in turn and refit densely: per point and output, the leave-one-out
    residual ``r``, predictive variance ``s`` (noise included), the move of the posterior mean
    at the removed point, and the drop of ``y^T A^-1 y``; ``n x k`` each."""
    X, Y = gp.inputs, gp.targets
    n, k = Y.shape
    noise = gp.likelihood.noise.reshape(1, k)
    m_full, _ = naive_posterior(gp, X)  # n x k

    def fit_term(g):
        x = g.inputs.expand(k, *g.inputs.shape)
        A = g.kernel(x, x).to_dense() + noise.reshape(k, 1, 1) * torch.eye(len(g.inputs)).to(x)
        y = g.targets.T.unsqueeze(-1)
        return (y * torch.linalg.solve(A, y)).sum((-1, -2))  # k

    full_fit = fit_term(gp)
    rows = []
    for i in range(n):
        keep = torch.arange(n, device=X.device) != i
        sub = gp.spawn(X[keep], Y[keep])
        mu, v = naive_posterior(sub, X[i : i + 1])  # 1 x k
        r, s = Y[i] - mu[0], v[0] + noise[0]
        rows.append(torch.stack([r, s, m_full[i] - mu[0], full_fit - fit_term(sub)]))
    r, s, moved, fit_drop = torch.stack(rows).unbind(1)  # n x k each
    return r, s, moved, fit_drop


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("periodic", [(), (0,)])
def test_score_is_the_standardised_leave_one_out_residual(gen, dtype, device, periodic):
    gp = random_gp(gen, 2, 2, n=25, periodic=periodic, dtype=torch.float64, device=device)
    with torch.no_grad():
        score64 = removal_scores(gp.factor()).T  # n x k
    r, s, moved, fit_drop = _brute_force(gp)
    tol = tolerances(torch.float64, loose=True).as_kwargs()
    torch.testing.assert_close(score64, r.square() / s, **tol)
    torch.testing.assert_close(score64, fit_drop, **tol)  # the drop of y^T A^-1 y
    # the mean at x_i moves by alpha_i v_-i = r s_lat / s, s_lat = s - sigma_n^2
    lat = s - gp.likelihood.noise.reshape(1, -1)
    torch.testing.assert_close(moved, r * lat / s, **tol)
    # float32: the same numbers from a float32 copy, and the same choice
    gp32 = gp.to(dtype)
    with torch.no_grad():
        score = removal_scores(gp32.factor()).T
        chosen = least_informative(gp32.factor(), 1)
    rel = 1e-8 if dtype == torch.float64 else 2e-2
    torch.testing.assert_close(score.double(), score64, rtol=rel, atol=rel * score64.max())
    brute = (r.square() / s).sum(1)
    assert chosen.tolist() == [int(brute.argmin())]


@pytest.mark.parametrize("device", devices())
def test_a_full_informative_set_removes_the_argmin_never_the_new_point(gen, device):
    src = random_gp(gen, 2, 2, n=12, device=device)
    gp = OnlineGP(2, 2, nu=0.0, capacity=12, eviction="informative", device=device)
    gp.gp.load_state_dict(src.state_dict())
    gp.add(src.inputs, src.targets)
    r, s, _, _ = _brute_force(gp.gp)
    order = torch.sort((r.square() / s).sum(1), stable=True).indices.tolist()
    X0 = gp.inputs.clone()
    far = torch.full((1, 2), 50.0, dtype=torch.float64, device=device)
    gp.add(far, torch.zeros(1, 2, dtype=torch.float64, device=device))  # scores 0 if it stayed
    keep = [i for i in range(12) if i != order[0]]
    assert torch.equal(gp.inputs[:-1], X0[keep]) and torch.equal(gp.inputs[-1], far[0])
    assert gp.n_evicted == 1 and len(gp) == 12
    # three at once over capacity: the 3 smallest scores of the set before removal
    r, s, _, _ = _brute_force(gp.gp)
    order = torch.sort((r.square() / s).sum(1), stable=True).indices.tolist()
    X0 = gp.inputs.clone()
    new = torch.rand(3, 2, generator=gen, dtype=torch.float64).to(device) + 10
    gp.add(new, torch.zeros(3, 2, dtype=torch.float64, device=device))
    keep = sorted(set(range(12)) - set(order[:3]))
    assert torch.equal(gp.inputs[:9], X0[keep]) and torch.equal(gp.inputs[9:], new)
    with torch.no_grad():
        m, v = gp.predict(X0)
    m_ref, v_ref = naive_posterior(gp.gp, X0)
    assert torch.allclose(m, m_ref, atol=1e-9) and torch.allclose(v, v_ref, atol=1e-9)


def test_ties_go_to_the_oldest():
    gp = OnlineGP(1, nu=0.0, capacity=5, eviction="informative")
    gp.add(torch.arange(5.0).double().unsqueeze(-1), torch.zeros(5))  # alpha = 0: all tie
    gp.add(torch.tensor([[9.0]]).double(), torch.zeros(1))
    assert gp.inputs[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0, 9.0]
    gp.add(torch.tensor([[7.0], [8.0]]).double(), torch.zeros(2))
    assert gp.inputs[:, 0].tolist() == [3.0, 4.0, 9.0, 7.0, 8.0]


def test_bad_eviction_is_rejected_naming_the_argument():
    with pytest.raises(InputValidationError, match="eviction"):
        OnlineGP(1, capacity=3, eviction="random")  # type: ignore[arg-type]
    gp = OnlineGP(1, capacity=3, eviction="informative")
    assert gp.eviction == "informative" and "eviction='informative'" in gp.extra_repr()


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("periodic", [(), (0,)])
def test_removing_any_points_equals_a_fresh_gp_on_the_rest(gen, dtype, device, periodic):
    gp = random_gp(gen, 3, 2, n=30, periodic=periodic, dtype=dtype, device=device)
    xq = (torch.rand(20, 3, generator=gen, dtype=dtype) * 4 - 2).to(device)
    seen = []
    gp.add_listener(seen.append)
    with torch.no_grad():
        generation = gp.factor().generation
    X, Y = gp.inputs.clone(), gp.targets.clone()
    gp.remove_data(torch.tensor([17, 3, 4, 29]))
    keep = [i for i in range(30) if i not in (3, 4, 17, 29)]
    assert torch.equal(gp.inputs, X[keep]) and torch.equal(gp.targets, Y[keep])
    assert [(c.kind, c.count, c.indices) for c in seen] == [("remove", 4, (3, 4, 17, 29))]
    fresh = gp.spawn(X[keep], Y[keep])
    tol = tolerances(dtype, loose=True).as_kwargs()
    with torch.no_grad():
        assert gp.factor().generation == generation  # from L alone
        torch.testing.assert_close(gp.factor().L, fresh.factor().L, **tol)
        torch.testing.assert_close(gp.factor().alpha, fresh.factor().alpha, **tol)
        m, v = gp.predict(xq)
    m_ref, v_ref = naive_posterior(fresh, xq)
    torch.testing.assert_close(m, m_ref, **tol)
    torch.testing.assert_close(v, v_ref, **tol)
    gp.remove_data([])  # nothing changed, nothing said
    gp.remove_data(range(len(keep)))
    assert gp.num_data == 0 and len(seen) == 2 and torch.all(gp.predict(xq)[0] == 0)


@pytest.mark.parametrize(
    "bad", [[0, 0], [30], [-1], [1.0], torch.tensor([[1]]), torch.tensor([0.5]), "1", [True]]
)
def test_bad_indices_are_rejected_and_nothing_changes(gen, bad):
    gp = random_gp(gen, 2, 1, n=30)
    X = gp.inputs.clone()
    seen = []
    gp.add_listener(seen.append)
    with pytest.raises(InputValidationError, match="indices"):
        gp.remove_data(bad)
    assert torch.equal(gp.inputs, X) and not seen


def _check(fq, xq):
    m, v = fq.predict(include_noise=True)
    with torch.no_grad():
        m_ref, v_ref = fq.gp.predict(xq, include_noise=True)
    atol = 1e-10 if m.dtype == torch.float64 else 2e-3
    torch.testing.assert_close(m, m_ref, rtol=0.0, atol=atol)
    torch.testing.assert_close(v, v_ref, rtol=0.0, atol=atol)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_fixed_queries_follow_removals_interleaved_with_appends(gen, dtype, device):
    kw = {"dtype": dtype, "device": device}
    gp = random_gp(gen, 3, 2, n=30, periodic=(0,), **kw)

    def rand(m):
        return (torch.rand(m, 3, generator=gen, dtype=dtype) * 4 - 2).to(device)

    xq = rand(60)
    fq = FixedQueries(gp, xq)
    _check(fq, xq)
    gp.remove_data([5])  # one cached point
    _check(fq, xq)
    assert (fq.recomputed, fq.removed) == (1, 1)
    # between two calls: removals of cached and of newly appended points, appends, an eviction
    gp.append_data(rand(3), torch.randn(3, 2, generator=gen, dtype=dtype).to(device))
    gp.remove_data([2, 10, 29, 30])  # 3 cached, 1 appended since
    gp.drop_first(2)
    gp.append_data(rand(2), torch.randn(2, 2, generator=gen, dtype=dtype).to(device))
    gp.set_targets(gp.targets * 0.5)
    gp.remove_data([gp.num_data - 1, 0, 7])
    _check(fq, xq)
    assert (fq.recomputed, fq.removed, fq.extended) == (1, 2, 1)
    fq.append_queries(rand(5))
    xq = fq.x.clone()
    gp.remove_data([0])  # the oldest only: the window shift of an eviction
    fq.remove_queries([0, 7, 64])
    xq = xq[[i for i in range(65) if i not in (0, 7, 64)]]
    assert torch.equal(fq.x, xq)
    _check(fq, xq)
    assert (fq.recomputed, fq.removed, fq.evicted) == (1, 2, 1)
    with pytest.raises(InputValidationError, match="rows"):
        fq.remove_queries([62])
    # an informative OnlineGP drives the same cache
    ogp = OnlineGP(3, 2, nu=0.0, capacity=12, eviction="informative", periodic=(0,), **kw)
    ogp.gp.load_state_dict(gp.state_dict())
    ogp.add(rand(12), torch.randn(12, 2, generator=gen, dtype=dtype).to(device))
    fq = FixedQueries(ogp.gp, xq)
    _check(fq, xq)
    for i in range(6):
        m = 1 + i % 2
        ogp.add(rand(m), torch.randn(m, 2, generator=gen, dtype=dtype).to(device))
        _check(fq, xq)
    assert fq.recomputed == 1 and fq.removed + fq.evicted == 6 and ogp.n_evicted == 9


def test_a_new_eviction_rule_is_one_class_registered_by_name():
    """The registry: a rule registered once is taken by OnlineGP and by the agent's
    configuration by its name; duplicates and nameless rules are refused."""
    from torchgpvi.config import AgentConfig
    from torchgpvi.gp.eviction import EVICTIONS, register_eviction

    class LargestTarget:
        name = "largest_target"

        def evict(self, gp, r):
            order = torch.argsort(gp.targets.abs().sum(-1), descending=True, stable=True)
            gp.remove_data(torch.sort(order[:r]).values)

    register_eviction(LargestTarget())
    try:
        gp = OnlineGP(1, nu=0.0, capacity=3, eviction="largest_target")
        for x, y in [(0.0, 1.0), (1.0, 5.0), (2.0, 2.0), (3.0, 0.5)]:
            gp.observe([x], y)
        assert gp.inputs[:, 0].tolist() == [0.0, 2.0, 3.0] and gp.n_evicted == 1
        cfg = AgentConfig.create(
            state_dim=1, action_low=-1.0, action_high=1.0, eviction_value="largest_target"
        )
        assert cfg.value.eviction == "largest_target"
        with pytest.raises(InputValidationError, match="already registered"):
            register_eviction(LargestTarget())
        with pytest.raises(InputValidationError, match="name"):
            register_eviction(object())  # type: ignore[arg-type]
    finally:
        EVICTIONS.pop("largest_target", None)
    with pytest.raises(InputValidationError, match="eviction"):
        OnlineGP(1, capacity=3, eviction="largest_target")
