"""FixedQueries: cached predictions at fixed queries equal fresh ones after every kind of change."""

from __future__ import annotations

import math

import pytest
import torch

from tests.gp.test_moments import naive_posterior, random_gp
from torchgpvi import settings
from torchgpvi.gp import FixedQueries


def _check(fq: FixedQueries, xq: torch.Tensor, noise: bool = False) -> None:
    m, v = fq.predict(include_noise=noise)
    m_ref, v_ref = fq.gp.predict(xq, include_noise=noise)
    assert m.shape == m_ref.shape and v.shape == v_ref.shape
    assert torch.allclose(m, m_ref, atol=1e-10), (m - m_ref).abs().max()
    assert torch.allclose(v, v_ref, atol=1e-10), (v - v_ref).abs().max()


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_equals_predict_through_target_changes_appends_and_new_hyperparameters(gen, periodic):
    gp = random_gp(gen, 3, 2, n=30, periodic=periodic)
    xq = torch.rand(200, 3, generator=gen, dtype=torch.float64) * 4 - 2
    fq = FixedQueries(gp, xq)
    _check(fq, xq)
    assert (fq.recomputed, fq.extended, fq.reused) == (1, 0, 0)
    # new targets only (what an eq. 9 projection does): reuse
    gp.set_targets(torch.randn(30, 2, generator=gen, dtype=torch.float64))
    _check(fq, xq, noise=True)
    assert fq.reused == 1 and fq.recomputed == 1
    # appended points (block Cholesky append): extend, one and three at a time, past capacity
    for m in (1, 3, 1, 1, 5):
        x_new = torch.rand(m, 3, generator=gen, dtype=torch.float64) * 4 - 2
        gp.append_data(x_new, torch.randn(m, 2, generator=gen, dtype=torch.float64))
        _check(fq, xq)
    assert fq.extended == 5 and fq.recomputed == 1
    assert torch.allclose(fq.predict()[0], naive_posterior(gp, xq)[0], atol=1e-9)
    # new hyperparameters: recompute
    gp.set_hyperparameters(lengthscale=0.7)
    _check(fq, xq)
    assert fq.recomputed == 2
    # the oldest points evicted (alone, and followed by appends): the posterior without them
    gp.set_train_data(gp.train_x[3:], gp.train_y[3:])
    _check(fq, xq)
    for _ in range(3):
        X, Y = gp.train_x, gp.train_y
        x_new = torch.rand(2, 3, generator=gen, dtype=torch.float64) * 4 - 2
        gp.set_train_data(X[1:], Y[1:])
        gp.append_data(x_new, torch.randn(2, 2, generator=gen, dtype=torch.float64))
        _check(fq, xq)
    assert fq.evicted == 4 and fq.recomputed == 2
    # a point removed from the middle: recompute
    X, Y = gp.train_x, gp.train_y
    gp.set_train_data(torch.cat([X[:5], X[6:]]), torch.cat([Y[:5], Y[6:]]))
    _check(fq, xq)
    assert fq.recomputed == 3
    # drift guard: a recomputation after refresh_every incremental updates
    fq.refresh_every = 1
    gp.append_data(torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 2).double())
    _check(fq, xq)
    gp.append_data(torch.ones(1, 3, dtype=torch.float64), torch.zeros(1, 2).double())
    _check(fq, xq)
    assert fq.recomputed == 4


def test_single_output_and_empty_gp(gen):
    gp = random_gp(gen, 2, 1, n=0)
    xq = torch.zeros(7, 2, dtype=torch.float64)
    fq = FixedQueries(gp, xq)
    m, v = fq.predict()
    assert m.shape == v.shape == (7,)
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
        xq = torch.rand(40, 3, generator=gen, dtype=torch.float64) * 4 - 2
        fq = FixedQueries(gp, xq)
        _check(fq, xq)
        for step in range(12):  # interleave query and support changes
            new = torch.rand(1 + step % 3, 3, generator=gen, dtype=torch.float64) * 4 - 2
            fq.append_queries(new)
            xq = torch.cat([xq, new])
            if step % 2:
                fq.drop_queries(2)
                xq = xq[2:]
            if step % 3 == 0:
                gp.append_data(new[:1] + 0.1, torch.randn(1, 2, generator=gen).double())
            if step % 4 == 0:
                gp.set_targets(torch.randn(gp.num_data, 2, generator=gen).double())
            assert torch.equal(fq.x, xq)
            _check(fq, xq, noise=bool(step % 2))
        if budget:
            assert fq.recomputed == 1 and fq.extended == 4, (fq.recomputed, fq.extended)
    with pytest.raises(ValueError, match="r"):
        fq.drop_queries(10**6)
