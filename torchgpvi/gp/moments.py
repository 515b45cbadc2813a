"""Closed-form moments of an SE-kernel GP at Gaussian (uncertain) inputs (paper eq. 7-8).

All functions here are pure tensor code on *b* independent outputs that share the query points.
Shapes follow one convention:

* support inputs ``X``: ``b x n x d`` (one support set per output; may be an expanded view),
* weights ``beta``: ``b x n`` (e.g. ``alpha = (K + sigma_n^2 I)^-1 y``),
* lengthscales ``ell``: ``b x d``; signal variances ``sf2``: ``b``,
* queries ``mu`` and their *diagonal* input variances ``var``: ``q x d``,
* results: ``q x b`` (or ``q x b x n`` for kernel expectations).

For the SE kernel ``k(x, x_i) = sf2 exp(-1/2 (x - x_i)^T Lambda^-1 (x - x_i))`` with
``Lambda = diag(ell^2)`` and ``x ~ N(mu, Sigma)``, ``Sigma = diag(var)``:

    E[k(x, x_i)] = sf2 |Lambda^-1 Sigma + I|^-1/2 exp(-1/2 (mu - x_i)^T (Lambda + Sigma)^-1 (mu - x_i))

i.e. the SE kernel with ``Lambda' = Lambda + Sigma`` and
``sf2' = |Lambda^-1 Sigma + I|^-1/2 sf2`` (eq. 8). The quadratic forms are evaluated as one
batched matrix product (``q x 3d`` times ``3d x n``) after centring, so no ``q x n x d``
temporary is built: the cost is that of one kernel matrix.

Everything is plain autograd: gradients w.r.t. ``mu``, ``var`` and the hyperparameters come for
free and are checked against finite differences in the tests.
"""

from __future__ import annotations

import torch

__all__ = [
    "expected_kernel",
    "expected_mean",
    "expected_moments",
    "se_cross_kernel",
]


def _quad_form(
    mu: torch.Tensor, X: torch.Tensor, inv_scale: torch.Tensor, center: torch.Tensor
) -> torch.Tensor:
    """``sum_j inv_scale[., j] (mu_j - X_ij)^2`` for all query/support pairs.

    Args:
        mu: ``q x d`` queries.
        X: ``b x n x d`` support inputs.
        inv_scale: ``b x q x d`` per-output, per-query inverse squared scales.
        center: ``b x 1 x d`` shift subtracted from both sides (reduces cancellation).

    Returns:
        ``b x q x n`` non-negative quadratic forms.
    """
    m = mu.unsqueeze(0) - center  # b x q x d
    x = X - center  # b x n x d
    a = torch.cat([inv_scale * m.square(), -2.0 * inv_scale * m, inv_scale], dim=-1)  # b x q x 3d
    ones = torch.ones_like(x)
    bmat = torch.cat([ones, x, x.square()], dim=-1)  # b x n x 3d
    return torch.matmul(a, bmat.transpose(-1, -2)).clamp_min(0.0)


def expected_kernel(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    X: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
) -> torch.Tensor:
    """``E_{x ~ N(mu, diag var)}[k(x, X)]`` for the SE-ARD kernel (eq. 8).

    Args:
        mu: ``q x d`` query means.
        var: ``q x d`` diagonal query variances (each query its own), or ``None`` for
            deterministic queries (then this is the plain cross-covariance ``k(mu, X)``).
        X: ``b x n x d`` support inputs.
        ell: ``b x d`` lengthscales.
        sf2: ``b`` signal variances.

    Returns:
        ``b x q x n`` expected kernel values.
    """
    ell2 = ell.square().unsqueeze(1)  # b x 1 x d
    center = X.mean(dim=1, keepdim=True) if X.shape[1] > 0 else torch.zeros_like(ell2)
    if var is None:
        inv_scale = (1.0 / ell2).expand(-1, mu.shape[0], -1)
        quad = _quad_form(mu, X, inv_scale, center)
        return sf2.view(-1, 1, 1) * torch.exp(-0.5 * quad)
    total = ell2 + var.unsqueeze(0)  # b x q x d  (Lambda + Sigma)
    inv_scale = 1.0 / total
    quad = _quad_form(mu, X, inv_scale, center)
    # |Lambda^-1 Sigma + I|^-1/2 = prod_j (ell_j^2 / (ell_j^2 + var_j))^1/2, as a log-sum.
    log_det_half = 0.5 * torch.log(ell2 * inv_scale).sum(-1, keepdim=True)  # b x q x 1
    return sf2.view(-1, 1, 1) * torch.exp(log_det_half - 0.5 * quad)


def se_cross_kernel(
    x: torch.Tensor, X: torch.Tensor, ell: torch.Tensor, sf2: torch.Tensor
) -> torch.Tensor:
    """Plain SE cross-covariance ``k(x, X)``: ``q x d`` and ``b x n x d`` -> ``b x q x n``."""
    return expected_kernel(x, None, X, ell, sf2)


def expected_mean(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
) -> torch.Tensor:
    """``E_{x ~ N(mu, diag var)}[sum_i beta_i k(x, x_i)]``: the moment-matched GP mean.

    Args:
        mu: ``q x d``; var: ``q x d`` or ``None``.
        X: ``b x n x d``; beta: ``b x n``; ell: ``b x d``; sf2: ``b``.

    Returns:
        ``q x b``.
    """
    kq = expected_kernel(mu, var, X, ell, sf2)  # b x q x n
    return torch.matmul(kq, beta.unsqueeze(-1)).squeeze(-1).transpose(0, 1)


def expected_moments(
    mu: torch.Tensor,
    var: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    kinv: torch.Tensor,
    kxx: torch.Tensor,
    n_images: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact mean and variance of a GP prediction at a Gaussian input (SE kernel, per output).

    With ``m(x) = sum_i beta_i k(x, x_i)`` and ``v(x) = k(x, x) - k(x, X) K^-1 k(X, x)``:

        mean = E[m(x)],   var = E[m(x)^2] - mean^2 + E[v(x)],

    using ``E[k(x, x_i) k(x, x_j)] = sf2^2 |2 Lambda^-1 Sigma + I|^-1/2
    exp(-1/4 (x_i - x_j)^T Lambda^-1 (x_i - x_j))
    exp(-1/2 (xbar_ij - mu)^T (Lambda / 2 + Sigma)^-1 (xbar_ij - mu))``, ``xbar_ij = (x_i + x_j)/2``.

    Periodic kernels written as a sum over ``n_images`` shifted copies of the support set are
    handled exactly: ``X`` and ``beta`` then hold ``n * n_images`` points ordered
    point-major (``X[:, i * n_images + k]`` is image ``k`` of point ``i``), and ``kinv`` is the
    ``n x n`` inverse of the periodic kernel matrix.

    Args:
        mu: ``q x d`` query means; var: ``q x d`` diagonal query variances.
        X: ``b x N x d`` support (``N = n * n_images``); beta: ``b x N``.
        ell: ``b x d``; sf2: ``b``.
        kinv: ``b x n x n`` inverse of ``K + sigma_n^2 I``.
        kxx: ``b`` prior variance ``k(x, x)`` (``sf2`` without images).
        n_images: number of images per support point.

    Returns:
        ``(mean, var)``, each ``q x b``. The variance is clamped at 0 against round-off.
    """
    b, N, d = X.shape
    n = N // n_images
    mean = expected_mean(mu, var, X, beta, ell, sf2)  # q x b
    ell2 = ell.square()  # b x d
    # exp(-1/4 (x_i - x_j)^T Lambda^-1 (x_i - x_j)): b x N x N
    xs = X / ell.unsqueeze(1)
    sq = (xs.unsqueeze(2) - xs.unsqueeze(1)).square().sum(-1)
    pair = torch.exp(-0.25 * sq)
    xbar = 0.5 * (X.unsqueeze(2) + X.unsqueeze(1))  # b x N x N x d
    s = 0.5 * ell2.unsqueeze(1) + var.unsqueeze(0)  # b x q x d  (Lambda/2 + Sigma)
    diff = xbar.unsqueeze(1) - mu.view(1, -1, 1, 1, d)  # b x q x N x N x d
    quad = (diff.square() / s.view(b, -1, 1, 1, d)).sum(-1)  # b x q x N x N
    log_det_half = 0.5 * torch.log(0.5 * ell2.unsqueeze(1) / s).sum(-1)  # b x q
    Q = (sf2.square().view(b, 1, 1, 1) * pair.unsqueeze(1)) * torch.exp(
        log_det_half.view(b, -1, 1, 1) - 0.5 * quad
    )  # b x q x N x N
    e_m2 = torch.einsum("bi,bqij,bj->qb", beta, Q, beta)
    Qr = Q.view(b, -1, n, n_images, n, n_images).sum(dim=(3, 5))  # b x q x n x n
    e_v = kxx.view(1, b) - torch.einsum("bij,bqji->qb", kinv, Qr)
    variance = (e_m2 - mean.square() + e_v).clamp_min(0.0)
    return mean, variance
