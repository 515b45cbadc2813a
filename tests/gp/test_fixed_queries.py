"""FixedQueries: cached predictions at fixed queries equal fresh ones after every kind of change.

The cache learns what changed from the GP's events (append / evict / targets / hyperparameters /
reset); these tests check each kind, and appends and evictions interleaved between two calls,
against :meth:`GaussianProcess.predict` (itself checked against a dense posterior).
"""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi import settings
from torchgpvi.gp import FixedQueries
from torchgpvi.testing import DTYPES, devices, naive_posterior, random_gp, tolerances


def _check(fq: FixedQueries, xq: torch.Tensor, noise: bool = False) -> None:
    m, v = fq.predict(include_noise=noise)
    with torch.no_grad():
        m_ref, v_ref = fq.gp.predict(xq, include_noise=noise)
    assert m.shape == m_ref.shape and v.shape == v_ref.shape
    if m.dtype == torch.float64:
        tol = {"rtol": 0.0, "atol": 1e-10}
    else:  # incremental float32 algebra: a few ulps of sigma_f^2 per update
        tol = {"rtol": 0.0, "atol": 2e-3}
    torch.testing.assert_close(m, m_ref, **tol)
    torch.testing.assert_close(v, v_ref, **tol)


def _rand(gen, *shape, dtype=torch.float64, device="cpu"):
    return (torch.rand(*shape, generator=gen, dtype=dtype) * 4 - 2).to(device)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("periodic", [(), (0,)])
def test_equals_predict_through_target_changes_appends_evictions_and_new_hyperparameters(
    gen, periodic, dtype, device
):
    kw = {"dtype": dtype, "device": device}
    gp = random_gp(gen, 3, 2, n=30, periodic=periodic, **kw)
    xq = _rand(gen, 200, 3, **kw)
    fq = FixedQueries(gp, xq)
    _check(fq, xq)
    assert (fq.recomputed, fq.extended, fq.reused) == (1, 0, 0)
    # new targets only (what an eq. 9 projection does): reuse
    gp.set_targets(torch.randn(30, 2, generator=gen, dtype=dtype).to(device))
    _check(fq, xq, noise=True)
    assert fq.reused == 1 and fq.recomputed == 1
    # appended points (block Cholesky append): extend, one and three at a time, past capacity
    for m in (1, 3, 1, 1, 5):
        gp.append_data(
            _rand(gen, m, 3, **kw), torch.randn(m, 2, generator=gen, dtype=dtype).to(device)
        )
        _check(fq, xq)
    assert fq.extended == 5 and fq.recomputed == 1
    tol = tolerances(dtype, loose=True).as_kwargs()
    torch.testing.assert_close(fq.predict()[0], naive_posterior(gp, xq)[0], **tol)
    # new hyperparameters: recompute
    gp.set_hyperparameters(lengthscale=0.7)
    _check(fq, xq)
    assert fq.recomputed == 2
    # the oldest points evicted (alone, and followed by appends): the posterior without them
    gp.drop_first(3)
    _check(fq, xq)
    for _ in range(3):
        gp.drop_first(1)
        gp.append_data(
            _rand(gen, 2, 3, **kw), torch.randn(2, 2, generator=gen, dtype=dtype).to(device)
        )
        _check(fq, xq)
    assert fq.evicted == 4 and fq.recomputed == 2
    # the data replaced wholesale (even by the same points shifted): recompute, no diffing
    X, Y = gp.inputs, gp.targets
    gp.set_train_data(X[1:], Y[1:])
    _check(fq, xq)
    assert fq.recomputed == 3 and fq.evicted == 4
    # drift guard: a recomputation after refresh_every incremental updates
    fq.refresh_every = 1
    gp.append_data(torch.zeros(1, 3, **kw), torch.zeros(1, 2, **kw))
    _check(fq, xq)
    gp.append_data(torch.ones(1, 3, **kw), torch.zeros(1, 2, **kw))
    _check(fq, xq)
    assert fq.recomputed == 4


@pytest.mark.parametrize("evictions", [(1,), (2, 3), (9,), (1, 1, 1, 1, 1, 1, 1, 1, 1, 1)])
def test_many_interleaved_evictions_and_appends_between_calls(gen, evictions):
    """Any number of evictions and appends between two calls is one eviction of their total
    from the cached points, then one extension (no limit on how many were dropped)."""
    gp = random_gp(gen, 2, 2, n=30)
    xq = _rand(gen, 50, 2)
    fq = FixedQueries(gp, xq)
    _check(fq, xq)
    for r in evictions:
        gp.drop_first(r)
        gp.append_data(_rand(gen, 2, 2), torch.randn(2, 2, generator=gen, dtype=torch.float64))
        gp.set_targets(gp.targets * 0.9)
    _check(fq, xq, noise=True)
    assert (fq.recomputed, fq.evicted, fq.extended) == (1, 1, 1)


def test_evicting_points_appended_since_the_last_call_recomputes(gen):
    gp = random_gp(gen, 2, 1, n=4)
    xq = _rand(gen, 20, 2)
    fq = FixedQueries(gp, xq)
    _check(fq, xq)
    gp.append_data(_rand(gen, 3, 2), torch.randn(3, 1, generator=gen, dtype=torch.float64))
    gp.drop_first(6)  # the 4 cached points and 2 of the new ones
    _check(fq, xq)
    assert fq.recomputed == 2 and fq.evicted == 0
    gp.drop_first(1)  # down to none
    _check(fq, xq)


def test_one_output_and_empty_gp(gen):
    gp = random_gp(gen, 2, 1, n=0)
    xq = torch.zeros(7, 2, dtype=torch.float64)
    fq = FixedQueries(gp, xq)
    m, v = fq.predict()
    assert m.shape == v.shape == (7, 1)
    assert torch.all(m == 0) and torch.allclose(v, gp.predict(xq)[1])
    gp.append_data(torch.ones(2, 2, dtype=torch.float64), torch.tensor([1.0, -1.0]).double())
    _check(fq, xq)


def test_over_the_memory_budget_it_predicts_without_a_cache(gen):
    gp = random_gp(gen, 2, 2, n=20)
    xq = torch.randn(50, 2, generator=gen, dtype=torch.float64)
    with settings.fixed_query_cache_mb(0.0):
        fq = FixedQueries(gp, xq)
        _check(fq, xq)
        gp.append_data(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, 2).double())
        _check(fq, xq)
        gp.drop_first(2)
        _check(fq, xq)


def test_rejects_bad_queries(gen):
    gp = random_gp(gen, 2, 1, n=5)
    with pytest.raises(ValueError, match="x"):
        FixedQueries(gp, torch.zeros(3, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="x"):
        FixedQueries(gp, torch.full((3, 2), math.nan, dtype=torch.float64))


@pytest.mark.parametrize("budget", [1024.0, 0.0])
def test_appending_and_dropping_queries_equals_predict(gen, budget):
    gp = random_gp(gen, 3, 2, n=25, periodic=(0,))
    with settings.fixed_query_cache_mb(budget):
        xq = _rand(gen, 40, 3)
        fq = FixedQueries(gp, xq)
        _check(fq, xq)
        for step in range(12):  # interleave query and support changes
            new = _rand(gen, 1 + step % 3, 3)
            fq.append_queries(new)
            xq = torch.cat([xq, new])
            if step % 2:
                fq.drop_queries(2)
                xq = xq[2:]
            if step % 3 == 0:
                gp.append_data(new[:1] + 0.1, torch.randn(1, 2, generator=gen).double())
            if step % 4 == 0:
                gp.set_targets(torch.randn(gp.num_data, 2, generator=gen).double())
            if step % 5 == 4:
                gp.drop_first(1)
            assert torch.equal(fq.x, xq)
            _check(fq, xq, noise=bool(step % 2))
        if budget:
            assert fq.recomputed == 1 and fq.extended == 4 and fq.evicted == 2, (
                fq.recomputed,
                fq.extended,
                fq.evicted,
            )
    with pytest.raises(ValueError, match="r"):
        fq.drop_queries(10**6)
