"""Uncertain-input moments (eq. 7-8) against Monte Carlo and finite differences.

The Monte-Carlo truth is computed from a *naive* posterior (GPyTorch's kernel matrix and a dense
``torch.linalg.solve``), independent of the cached factors and closed forms under test.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi.gp import GaussianProcess

N_MC = 100_000


def naive_posterior(gp: GaussianProcess, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and latent variance ``q x k`` from dense algebra on GPyTorch's kernel."""
    X, Y = gp.train_x, gp.model.train_targets  # n x d, k x n
    k = gp.num_outputs
    with torch.no_grad():
        kern = gp.kernel
        Kxx = kern(X.expand(k, *X.shape), X.expand(k, *X.shape)).to_dense()
        noise = gp.likelihood.noise.reshape(k, 1, 1)
        A = Kxx + noise * torch.eye(X.shape[0], dtype=X.dtype)
        Ks = kern(x.expand(k, *x.shape), X.expand(k, *X.shape)).to_dense()  # k x q x n
        kss = kern(x.expand(k, *x.shape), x.expand(k, *x.shape), diag=True)  # k x q
        sol = torch.linalg.solve(A, Ks.transpose(-1, -2))  # k x n x q
        mean = (Ks @ torch.linalg.solve(A, Y.unsqueeze(-1))).squeeze(-1)
        var = kss - (Ks.transpose(-1, -2) * sol).sum(-2)
    return mean.T, var.T


def random_gp(gen: torch.Generator, d: int, k: int, n: int, periodic=(), dtype=torch.float64):
    X = torch.rand(n, d, generator=gen, dtype=dtype) * 4 - 2
    if periodic:
        X[:, list(periodic)] = (
            torch.rand(n, len(periodic), generator=gen, dtype=dtype) * 2 * math.pi - math.pi
        )
    Y = torch.randn(n, k, generator=gen, dtype=dtype)
    gp = GaussianProcess(X, Y if k > 1 else Y[:, 0], periodic=periodic)
    ell = 0.3 + 1.5 * torch.rand(k, d, generator=gen, dtype=dtype)
    for p in periodic:
        ell[:, p] = ell[:, p].clamp_max(1.5)
    gp.set_hyperparameters(
        lengthscale=ell,
        outputscale=0.2 + 2 * torch.rand(k, generator=gen, dtype=dtype),
        noise=1e-3 + 0.1 * torch.rand(k, generator=gen, dtype=dtype),
    )
    return gp


def mc_moments(gp, mu, var, gen):
    """Per query: MC mean of m(x), its SE, MC predictive variance and its SE (q x k each)."""
    out = []
    for i in range(mu.shape[0]):
        eps = torch.randn(N_MC, mu.shape[1], generator=gen, dtype=mu.dtype)
        xs = mu[i] + var[i].sqrt() * eps
        m, v = naive_posterior(gp, xs)  # N x k
        mm = m.mean(0)
        se_m = m.std(0) / math.sqrt(N_MC)
        z = (m - mm).square() + v
        out.append((mm, se_m, z.mean(0), z.std(0) / math.sqrt(N_MC)))
    return [torch.stack(t) for t in zip(*out)]


CASES = [  # (d, k, periodic, variance scale)
    (1, 1, (), 0.01),
    (1, 2, (), 1.0),
    (2, 1, (), 0.3),
    (2, 3, (0,), 0.5),
    (3, 2, (), 0.05),
    (4, 1, (), 2.0),
    (4, 3, (1,), 0.2),
]


@pytest.mark.parametrize("d,k,periodic,vscale", CASES)
def test_expected_mean_and_moments_match_monte_carlo(gen, d, k, periodic, vscale):
    gp = random_gp(gen, d, k, n=25, periodic=periodic)
    q = 3
    mu = torch.rand(q, d, generator=gen, dtype=torch.float64) * 2 - 1
    var = vscale * (0.2 + torch.rand(q, d, generator=gen, dtype=torch.float64))
    with torch.no_grad():
        em = gp.expected_mean(mu, var)
        mo_m, mo_v = gp.expected_moments(mu, var)
    em = em.reshape(q, k)
    mo_m, mo_v = mo_m.reshape(q, k), mo_v.reshape(q, k)
    mc_m, se_m, mc_v, se_v = mc_moments(gp, mu, var, gen)
    assert torch.all((em - mc_m).abs() <= 4 * se_m + 1e-10), (em, mc_m, se_m)
    assert torch.allclose(mo_m, em, atol=1e-12)
    assert torch.all((mo_v - mc_v).abs() <= 4 * se_v + 1e-10), (mo_v, mc_v, se_v)


def test_batched_queries_match_one_by_one(gen):
    gp = random_gp(gen, 2, 2, n=30)
    mu = torch.randn(4, 5, 2, generator=gen, dtype=torch.float64)
    var = torch.rand(4, 5, 2, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        batched = gp.expected_mean(mu, var)
        assert batched.shape == (4, 5, 2)
        single = torch.stack(
            [gp.expected_mean(mu[i, j], var[i, j]) for i in range(4) for j in range(5)]
        ).reshape(4, 5, 2)
        bm, bv = gp.expected_moments(mu, var)
    assert torch.allclose(batched, single, atol=1e-12)
    assert bm.shape == bv.shape == (4, 5, 2)


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_zero_variance_reduces_to_predict(gen, periodic):
    gp = random_gp(gen, 2, 2, n=20, periodic=periodic)
    mu = torch.rand(6, 2, generator=gen, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        m, v = gp.predict(mu)
        nm, nv = naive_posterior(gp, mu)
        assert torch.allclose(m, nm, atol=1e-10) and torch.allclose(v, nv, atol=1e-10)
        for eps in (0.0, 1e-12):
            em = gp.expected_mean(mu, torch.full_like(mu, eps))
            mm, mv = gp.expected_moments(mu, torch.full_like(mu, eps))
            assert torch.allclose(em, m, atol=1e-8)
            assert torch.allclose(mm, m, atol=1e-8)
            assert torch.allclose(mv, v, atol=1e-7)


def test_gradcheck_wrt_mu_and_var(gen):
    gp = random_gp(gen, 2, 2, n=15, periodic=(0,))
    for p in gp.parameters():
        p.requires_grad_(False)
    mu = torch.randn(3, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    var = (0.1 + torch.rand(3, 2, generator=gen, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m, v: gp.expected_mean(m, v), (mu, var))
    assert torch.autograd.gradcheck(lambda m, v: gp.expected_moments(m, v), (mu, var))


def test_gradient_wrt_hyperparameters_matches_finite_differences(gen):
    gp = random_gp(gen, 2, 1, n=12)
    mu = torch.randn(4, 2, generator=gen, dtype=torch.float64)
    var = 0.1 + torch.rand(4, 2, generator=gen, dtype=torch.float64)
    raw = gp.kernel.base_kernel.raw_lengthscale
    gp.expected_mean(mu, var).sum().backward()
    analytic = raw.grad.clone()
    h = 1e-6
    fd = torch.zeros_like(raw)
    for j in range(raw.shape[-1]):
        with torch.no_grad():
            raw[..., j] += h
            up = gp.expected_mean(mu, var).sum()
            raw[..., j] -= 2 * h
            down = gp.expected_mean(mu, var).sum()
            raw[..., j] += h
        fd[..., j] = (up - down) / (2 * h)
    assert torch.allclose(analytic, fd, rtol=1e-5, atol=1e-8)


def test_float32_agrees_with_float64(gen):
    gp64 = random_gp(gen, 2, 2, n=40)
    gp32 = GaussianProcess(gp64.train_x.float(), gp64.train_y.float())
    h = gp64.hyperparameters()
    gp32.set_hyperparameters(h.lengthscale.float(), h.outputscale.float(), h.noise.float())
    mu = torch.randn(10, 2, generator=gen, dtype=torch.float64)
    var = torch.rand(10, 2, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        e64 = gp64.expected_mean(mu, var)
        e32 = gp32.expected_mean(mu.float(), var.float())
        m32, v32 = gp32.predict(mu.float())
    assert e32.dtype == torch.float32 and m32.dtype == torch.float32
    assert torch.allclose(e32.double(), e64, atol=1e-3)


@pytest.mark.cuda
def test_cuda_matches_cpu(gen):
    gp = random_gp(gen, 2, 2, n=30, periodic=(0,))
    mu = torch.randn(8, 2, generator=gen, dtype=torch.float64)
    var = torch.rand(8, 2, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        cpu = gp.expected_mean(mu, var)
        gp_cuda = gp.to("cuda")
        gpu = gp_cuda.expected_mean(mu.cuda(), var.cuda())
    assert gpu.device.type == "cuda"
    assert torch.allclose(gpu.cpu(), cpu, atol=1e-10)
