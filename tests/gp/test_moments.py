"""Uncertain-input moments (eq. 7-8) against Monte Carlo and finite differences.

The Monte-Carlo truth is computed from a *naive* posterior (GPyTorch's kernel matrix and a dense
``torch.linalg.solve``, :func:`torchgpvi.testing.naive_posterior`), independent of the cached
factors and closed forms under test. The Monte-Carlo and gradient checks run in float64 (their
tolerances are statistical or finite-difference ones); the shape, batching and reduction checks
run in every dtype on every device.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.gp import GaussianProcess, moments
from torchgpvi.testing import DTYPES, devices, naive_posterior, random_gp, tolerances

N_MC = 40_000  # the tolerances are 4 Monte-Carlo standard errors of this many draws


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


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_batched_queries_match_one_by_one(gen, dtype, device):
    gp = random_gp(gen, 2, 2, n=30, dtype=dtype, device=device)
    kw = {"dtype": dtype}
    mu = torch.randn(4, 5, 2, generator=gen, **kw).to(device)
    var = torch.rand(4, 5, 2, generator=gen, **kw).to(device)
    tol = tolerances(dtype, loose=True)  # a reduction over n support points
    with torch.no_grad():
        batched = gp.expected_mean(mu, var)
        assert batched.shape == (4, 5, 2) and batched.dtype == dtype
        single = torch.stack(
            [gp.expected_mean(mu[i, j], var[i, j]) for i in range(4) for j in range(5)]
        ).reshape(4, 5, 2)
        bm, bv = gp.expected_moments(mu, var)
    torch.testing.assert_close(batched, single, **tol.as_kwargs())
    assert bm.shape == bv.shape == (4, 5, 2)
    torch.testing.assert_close(bm, batched, **tol.as_kwargs())


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("periodic", [(), (0,)])
def test_zero_variance_reduces_to_predict(gen, periodic, dtype, device):
    gp = random_gp(gen, 2, 2, n=20, periodic=periodic, dtype=dtype, device=device)
    mu = (torch.rand(6, 2, generator=gen, dtype=dtype) * 2 - 1).to(device)
    tol = tolerances(dtype, loose=True).as_kwargs()
    # expected_moments' variance is E[m^2] - E[m]^2 + k(x, x) - tr(K^-1 Q): in float32 the
    # cancellation costs up to 1e-2 of sigma_f^2 (measured 1.1e-3, periodic 9.7e-3), so there
    # it is only checked to be a variance; float64 agrees to the loose tolerance
    with torch.no_grad():
        m, v = gp.predict(mu)
        nm, nv = naive_posterior(gp, mu)
        torch.testing.assert_close(m, nm, **tol)
        torch.testing.assert_close(v, nv, **tol)
        for eps in (0.0, 1e-12):
            em = gp.expected_mean(mu, torch.full_like(mu, eps))
            mm, mv = gp.expected_moments(mu, torch.full_like(mu, eps))
            torch.testing.assert_close(em, m, **tol)
            torch.testing.assert_close(mm, m, **tol)
            if dtype == torch.float64:
                torch.testing.assert_close(mv, v, **tol)
            else:
                assert bool((mv >= 0).all()) and bool(((mv - v).abs() < 2e-2).all())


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
    gp32 = GaussianProcess(gp64.inputs.float(), gp64.targets.float())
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


@pytest.mark.parametrize("periodic", [(), (0,)])
def test_cached_support_features_follow_every_change(gen, periodic):
    """The support side of the fast path is cached on the factor (act and the sweeps reuse
    it); after new targets (kept), appended, dropped and removed points (recomputed) every
    prediction still matches the dense reference."""
    gp = random_gp(gen, 2, 2, n=20, periodic=periodic)
    x = torch.rand(7, 2, generator=gen, dtype=torch.float64) * 4 - 2
    var = 0.1 + 0.2 * torch.rand(7, 2, generator=gen, dtype=torch.float64)

    def check():
        with torch.no_grad():
            f = gp.factor()
            # the cached path against the same formulas computed from scratch
            uncached_k = moments.se_cross_kernel(
                x, f.X, f.lengthscale, f.outputscale, **f.kernel_kwargs
            )
            torch.testing.assert_close(f.cross_kernel(x), uncached_k, rtol=1e-12, atol=1e-14)
            uncached_m = moments.expected_mean(
                x, var, f.X, f.alpha, f.lengthscale, f.outputscale, **f.kernel_kwargs
            )
            torch.testing.assert_close(gp.expected_mean(x, var), uncached_m, rtol=1e-12, atol=1e-12)
            # and the posterior against dense algebra on the GP's current data (stale
            # features would be off by O(1); the tolerance is round-off behind a solve)
            mean, v = gp.predict(x)
            ref_m, ref_v = naive_posterior(gp, x)
            torch.testing.assert_close(mean, ref_m, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(v, ref_v, rtol=1e-5, atol=1e-6)
        return f.support_features()

    first = check()
    with torch.no_grad():  # the cached factor (in grad mode each call builds a graph)
        assert gp.factor().support_features() is first  # computed once per factor
    gp.set_targets(torch.randn(20, 2, generator=gen, dtype=torch.float64))
    assert check() is first  # same inputs: the features carry over
    gp.append_data(torch.rand(3, 2, generator=gen, dtype=torch.float64), torch.zeros(3, 2))
    appended = check()
    assert appended is not first and appended.num_data == 23
    gp.drop_first(2)
    assert check().num_data == 21
    gp.remove_data([0, 5])
    assert check().num_data == 19


# ------------------------------------------------------------------ truncated periodic images
@pytest.mark.parametrize("scale2", [0.05, 0.2, 0.6, 2.0])
@pytest.mark.parametrize("M", [0, 1, 2])
def test_image_bound_bounds_the_omitted_images_brute_force(scale2, M):
    """The summed weight of the images ``|m| > M`` (up to 60, past which nothing is left) at
    every wrapped difference is below :func:`moments.image_bound`, which is not loose by more
    than the geometric tail and the two-sided factor."""
    P = 2 * math.pi
    delta = torch.linspace(-P / 2, P / 2, 2001, dtype=torch.float64)
    m = torch.arange(-60, 61, dtype=torch.float64)
    w = torch.exp(-(delta.view(-1, 1) + m * P).square() / (2 * scale2))
    omitted = w[:, m.abs() > M].sum(1).max().item()
    bound = moments.image_bound(scale2, P, M)
    assert omitted <= bound * (1 + 1e-12) + 1e-300
    if omitted > 1e-250:
        assert bound <= 2.5 * omitted


def test_images_needed_is_the_fewest_within_the_tolerance():
    P = 2 * math.pi
    assert moments.images_needed([0.1], P, 0.0, 1) == 1  # 0: no truncation
    assert moments.images_needed([], P, 1e-10, 1) == 1  # nothing periodic
    assert moments.images_needed([0.1], P, 1e-10, 1) == 0
    assert moments.images_needed([5.0], P, 1e-10, 1) == 1  # wide: never more than n_max
    assert moments.images_needed([5.0], P, 1e-10, 3) == 2
    # the widest coordinate rules, with the factor 2^c for c = 2 coordinates: one image more
    assert moments.images_needed([0.1, 5.0], P, 1e-10, 3) == 3
    assert moments.images_needed([0.1, 5.0], P, 1e-9, 3) == 2
    for s2 in (0.05, 0.15, 0.3, 1.0, 3.0):
        m = moments.images_needed([s2], P, 1e-10, 4)
        assert 2 * moments.image_bound(s2, P, m) <= 1e-10 or m == 4
        assert m == 0 or 2 * moments.image_bound(s2, P, m - 1) > 1e-10


@pytest.mark.parametrize("ell_angle", [0.25, 0.4, 0.5, 1.2])
def test_truncated_expected_mean_is_within_its_stated_bound_of_the_full_sum(gen, ell_angle):
    """On random periodic GPs the expected mean with the images ``images_needed`` allows moves
    by at most ``tolerance x sf2 x ||alpha||_1`` (and 1e-6 relative) from the full sum."""
    tol = 1e-10
    for _ in range(5):
        gp = random_gp(gen, 2, 1, n=60, periodic=(0,))
        ell = gp.factor().lengthscale.clone()
        ell[:, 0] = ell_angle
        gp.set_hyperparameters(lengthscale=ell)
        mu = torch.rand(400, 2, generator=gen, dtype=torch.float64) * 8 - 4
        var = 0.01 * torch.rand(400, 2, generator=gen, dtype=torch.float64)
        c = gp.factor()
        M = c.images_needed(tuple(var.amax(0).tolist()), tol)
        assert M == (0 if ell_angle < 0.45 else 1)
        with torch.no_grad():
            full = gp.expected_mean(mu, var)
            cut = gp.expected_mean(mu, var, n_images=M)
            zero = gp.expected_mean(mu, var, n_images=0)
        bound = tol * c.outputscale * c.alpha.abs().sum()
        assert (cut - full).abs().max() <= bound
        assert ((cut - full).abs() <= 1e-6 * full.abs() + 1e-300).all()
        if ell_angle > 1:  # where the rule keeps the images, leaving them out is visible
            assert (zero - full).abs().max() > 1e3 * bound


@pytest.mark.parametrize(
    "periodic, ell_first, k", [((0,), 0.3, 1), ((0,), 1.2, 1), ((), 0.5, 1), ((), 0.4, 2)]
)
def test_the_per_term_cutoff_stays_within_its_stated_bound_of_the_full_sum(
    gen, periodic, ell_first, k
):
    """Random GPs (periodic or not, one or two outputs), queries spread over the box: the cut
    sum moves by at most ``cutoff x sf2 x K x ||alpha||_1`` (and 1e-6 relative) per output,
    short lengthscales drop most terms, and cutoff 0 is the full sum bit for bit."""
    cut = 1e-10
    for _ in range(3):
        gp = random_gp(gen, 2, k, n=80, periodic=periodic)
        ell = gp.factor().lengthscale.clone()
        ell[:, 0] = ell_first
        gp.set_hyperparameters(lengthscale=ell)
        mu = torch.rand(700, 2, generator=gen, dtype=torch.float64) * 8 - 4
        var = 0.05 * torch.rand(700, 2, generator=gen, dtype=torch.float64)
        c = gp.factor()
        with torch.no_grad():
            full = gp.expected_mean(mu, var)
            got = gp.expected_mean(mu, var, cutoff=cut)
            assert torch.equal(gp.expected_mean(mu, var, cutoff=0.0), full)
            kw = c.kernel_kwargs
            f = c.support_features(kw["n_images"])
            A = moments.query_features(
                mu, var, f, c.lengthscale, c.outputscale, kw["periodic"], kw["period"]
            )
            w = c.alpha.unsqueeze(1).expand(-1, f.images, -1).reshape(k, -1, 1)
            _, computed = moments.sum_exp_products_cutoff(A, f.Bt, w, cut, rows=64)
        bound = cut * c.outputscale * f.images * c.alpha.abs().sum(-1)  # per output
        assert ((got - full).abs() <= bound).all()
        assert ((got - full).abs() <= 1e-6 * full.abs().amax(0)).all()
        total = k * mu.shape[0] * f.Bt.shape[-1]
        assert 0 < computed < total
        if periodic and ell_first < 0.6:  # short against the images' span: most terms go
            assert computed < 0.5 * total


def test_the_cutoff_refuses_a_bound_outside_zero_one(gen):
    gp = random_gp(gen, 2, 1, n=10)
    mu = torch.zeros(3, 2, dtype=torch.float64)
    with pytest.raises(InputValidationError, match="cutoff"):
        gp.expected_mean(mu, mu, cutoff=1.0)
    with pytest.raises(InputValidationError, match="cutoff"):
        gp.expected_mean(mu, mu, cutoff=-1e-3)
