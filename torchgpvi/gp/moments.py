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

    E[k(x, x_i)] = sf2 |Lambda^-1 Sigma + I|^-1/2
                   exp(-1/2 (mu - x_i)^T (Lambda + Sigma)^-1 (mu - x_i))

i.e. the SE kernel with ``Lambda' = Lambda + Sigma`` and
``sf2' = |Lambda^-1 Sigma + I|^-1/2 sf2`` (eq. 8). The quadratic forms are evaluated as one
batched matrix product (``q x 3d`` times ``3d x n``) after centring, so no ``q x n x d``
temporary is built: the cost is that of one kernel matrix.

Periodic coordinates (angles) use the *wrapped Gaussian* form of the SE kernel,
``sum_{m=-M..M} exp(-(wrap(x_p - x_ip) + m P)^2 / (2 ell_p^2))``: the wrapped difference is taken
per pair and ``2M + 1`` images are summed. For an uncertain input the same holds with
``ell_p^2 + var_p`` in place of ``ell_p^2``; the omitted images weigh less than
``2 exp(-((2M + 1) P / 2)^2 / (2 (ell_p^2 + var_p)))`` relative to the kept ones (``M = 1``,
``ell_p = P / 4``, no input variance: ``3e-8``).

Everything is plain autograd: gradients w.r.t. ``mu``, ``var`` and the hyperparameters come for
free and are checked against finite differences in the tests.
"""

from __future__ import annotations

import math

import torch

from torchgpvi.gp.product_form import (
    LOG_TINY,
    SupportFeatures,
    cutoff_radius,
    image_bound,
    images_needed,
    query_features,
    sum_exp_products,
    sum_exp_products_cutoff,
    support_features,
    wrap_difference,
)

__all__ = [
    "SupportFeatures",
    "expected_kernel",
    "periodic_kxx",
    "expected_mean",
    "expected_mean_columns",
    "expected_moments",
    "image_bound",
    "images_needed",
    "se_cross_kernel",
    "cutoff_radius",
    "sum_exp_products_cutoff",
    "query_features",
    "support_features",
    "uses_product_form",
    "LOG_TINY",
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


def uses_product_form(mu: torch.Tensor) -> bool:
    """The product form is used in float64 (in float32 its cancellation costs ~1e-3)."""
    return mu.dtype == torch.float64


def expected_kernel(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    X: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
    features: SupportFeatures | None = None,
) -> torch.Tensor:
    """``E_{x ~ N(mu, diag var)}[k(x, X)]`` for the SE-ARD kernel (eq. 8).

    Args:
        mu: ``q x d`` query means.
        var: ``q x d`` diagonal query variances (each query its own), or ``None`` for
            deterministic queries (then this is the plain cross-covariance ``k(mu, X)``).
        X: ``b x n x d`` support inputs.
        ell: ``b x d`` lengthscales.
        sf2: ``b`` signal variances.
        periodic: indices of periodic coordinates (wrapped-Gaussian form, see module docs).
        period: their period.
        n_images: ``M``, images on each side.
        features: :func:`support_features` of ``X`` (with these ``periodic``, ``period``,
            ``n_images``), if already computed.

    Returns:
        ``b x q x n`` expected kernel values.
    """
    b, n, d = X.shape
    q = mu.shape[0]
    if uses_product_form(mu):
        f = features if features is not None else support_features(X, periodic, period, n_images)
        A = query_features(mu, var, f, ell, sf2, periodic, period)
        out = torch.exp(torch.matmul(A, f.Bt).clamp_min(LOG_TINY))  # b x q x Kn
        return out.view(b, q, f.images, n).sum(2) if f.images > 1 else out
    ell2 = ell.square().unsqueeze(1)  # b x 1 x d
    if var is None:
        inv_scale = (1.0 / ell2).expand(b, q, d)
        log_c = None
    else:
        inv_scale = 1.0 / (ell2 + var.unsqueeze(0))  # b x q x d  (Lambda + Sigma)^-1
        # |Lambda^-1 Sigma + I|^-1/2 = prod_j (ell_j^2 / (ell_j^2 + var_j))^1/2, as a log-sum.
        log_c = 0.5 * torch.log(ell2 * inv_scale).sum(-1, keepdim=True)  # b x q x 1
    if periodic:
        keep = [j for j in range(d) if j not in periodic]
        per = list(periodic)
    else:
        keep, per = list(range(d)), []
    if keep:
        idx = keep if per else slice(None)
        Xk = X[..., idx]
        center = (
            Xk.mean(dim=1, keepdim=True)
            if n > 0
            else torch.zeros(b, 1, Xk.shape[-1], dtype=X.dtype, device=X.device)
        )
        log_k = -0.5 * _quad_form(mu[:, idx], Xk, inv_scale[..., idx], center)
    else:
        log_k = torch.zeros(b, q, n, dtype=mu.dtype, device=mu.device)
    if log_c is not None:
        log_k = log_k + log_c
    images = []
    for p in per:
        # wrapped difference in [-P/2, P/2); the m = 0 image joins the log-sum, the others are
        # exp(-h mP (mP -+ 2 delta)) relative to it (each <= 1, so nothing overflows)
        delta = mu[:, p].view(1, q, 1) - X[:, :, p].view(b, 1, n)
        delta = delta - period * torch.round(delta * (1.0 / period))  # b x q x n, wrapped
        h = 0.5 * inv_scale[..., p].unsqueeze(-1)  # b x q x 1
        log_k = log_k - h * delta.square()
        if n_images:
            two_d = 2.0 * delta
            acc = None
            for m in range(1, n_images + 1):
                hm = h * (m * period)
                t = torch.exp(-hm * (m * period - two_d)) + torch.exp(-hm * (m * period + two_d))
                acc = t if acc is None else acc + t
            images.append(acc)
    out = sf2.view(-1, 1, 1) * torch.exp(log_k)
    for acc in images:
        out = out + out * acc
    return out


def periodic_kxx(
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...],
    period: float = 2 * math.pi,
    n_images: int = 1,
) -> torch.Tensor:
    """Prior variance ``k(x, x)``: ``sf2`` times the images' weight at zero difference (``b``)."""
    out = sf2.clone()
    for p in periodic:
        m = torch.arange(-n_images, n_images + 1, dtype=ell.dtype, device=ell.device) * period
        out = out * torch.exp(-0.5 * (m.view(1, -1) / ell[:, p : p + 1]).square()).sum(-1)
    return out


def se_cross_kernel(
    x: torch.Tensor,
    X: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
    features: SupportFeatures | None = None,
) -> torch.Tensor:
    """Plain SE cross-covariance ``k(x, X)``: ``q x d`` and ``b x n x d`` -> ``b x q x n``
    (``features``: see :func:`expected_kernel`)."""
    return expected_kernel(x, None, X, ell, sf2, periodic, period, n_images, features)


def expected_mean(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
    features: SupportFeatures | None = None,
    cutoff: float = 0.0,
) -> torch.Tensor:
    """``E_{x ~ N(mu, diag var)}[sum_i beta_i k(x, x_i)]``: the moment-matched GP mean.

    Args:
        mu: ``q x d``; var: ``q x d`` or ``None``.
        X: ``b x n x d``; beta: ``b x n``; ell: ``b x d``; sf2: ``b``.
        periodic, period, n_images, features: see :func:`expected_kernel`.
        cutoff: drop the terms below this bound (:func:`sum_exp_products_cutoff`: each result
            moves by at most ``cutoff x sf2 x K x ||beta||_1``); used on the CPU without
            autograd in float64, ignored elsewhere (``0``: every term).

    Returns:
        ``q x b``.
    """
    cols = expected_mean_columns(
        mu, var, X, beta.unsqueeze(-1), ell, sf2, periodic, period, n_images, features, cutoff
    )
    return cols[..., 0]


def expected_mean_columns(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
    features: SupportFeatures | None = None,
    cutoff: float = 0.0,
) -> torch.Tensor:
    """:func:`expected_mean` for ``c`` weight columns at once, sharing the kernel terms:
    ``E_{x ~ N(mu, diag var)}[sum_i beta_ic k(x, x_i)]``.

    The averaging value backup (:class:`~torchgpvi.value_iteration.QFunction`) needs two:
    the targets and ones (the expected kernel mass), for one ``exp`` per term.

    Args:
        mu: ``q x d``; var: ``q x d`` or ``None``.
        X: ``b x n x d``; beta: ``b x n x c``; ell: ``b x d``; sf2: ``b``.
        periodic, period, n_images, features, cutoff: see :func:`expected_mean`.

    Returns:
        ``q x b x c``.
    """
    b, n, c = beta.shape
    if uses_product_form(mu):
        f = features if features is not None else support_features(X, periodic, period, n_images)
        A = query_features(mu, var, f, ell, sf2, periodic, period)
        Bt, K = f.Bt, f.images
        bk = beta.unsqueeze(1).expand(b, K, n, c).reshape(b, K * n, c)  # b x K n x c
        if torch.is_grad_enabled() and (A.requires_grad or Bt.requires_grad or bk.requires_grad):
            e = torch.exp(torch.matmul(A, Bt).clamp_min(LOG_TINY))  # b x q x K n
            return torch.matmul(e, bk).transpose(0, 1)
        if cutoff > 0.0 and mu.device.type == "cpu":
            cols = [sum_exp_products_cutoff(A, Bt, bk[..., j : j + 1], cutoff)[0] for j in range(c)]
            return torch.stack(cols, dim=-1).transpose(0, 1)
        return sum_exp_products(A, Bt, bk).transpose(0, 1)
    kq = expected_kernel(mu, var, X, ell, sf2, periodic, period, n_images)  # b x q x n
    return torch.matmul(kq, beta).transpose(0, 1)


def expected_moments(
    mu: torch.Tensor,
    var: torch.Tensor,
    X: torch.Tensor,
    beta: torch.Tensor,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    kinv: torch.Tensor,
    kxx: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact mean and variance of a GP prediction at a Gaussian input (SE kernel, per output).

    With ``m(x) = sum_i beta_i k(x, x_i)`` and ``v(x) = k(x, x) - k(x, X) K^-1 k(X, x)``:

        mean = E[m(x)],   var = E[m(x)^2] - mean^2 + E[v(x)],

    using ``E[k(x, x_i) k(x, x_j)] = sf2^2 |2 Lambda^-1 Sigma + I|^-1/2
    exp(-1/4 (x_i - x_j)^T Lambda^-1 (x_i - x_j))
    exp(-1/2 (xbar_ij - mu)^T (Lambda / 2 + Sigma)^-1 (xbar_ij - mu))``,
    ``xbar_ij = (x_i + x_j) / 2``.

    Periodic coordinates: each support point is replaced, per query, by its images around the
    query mean (the nearest image and ``n_images + 1`` more on each side), so the periodic kernel
    is a plain sum of SE kernels there and the formulas above stay exact (to the truncation).

    Args:
        mu: ``q x d`` query means; var: ``q x d`` diagonal query variances.
        X: ``b x n x d`` support; beta: ``b x n``.
        ell: ``b x d``; sf2: ``b``.
        kinv: ``b x n x n`` inverse of ``K + sigma_n^2 I``.
        kxx: ``b`` prior variance ``k(x, x)``.
        periodic, period, n_images: see :func:`expected_kernel`.

    Returns:
        ``(mean, var)``, each ``q x b``. The variance is clamped at 0 against round-off.
        Memory is ``O(b q n^2 K^2 d)`` with ``K`` images: meant for a few queries.
    """
    b, n, d = X.shape
    q = mu.shape[0]
    Xq = X.unsqueeze(1).expand(b, q, n, d)  # b x q x n x d
    K = 1
    if periodic:
        per = list(periodic)
        mu_p = mu[:, per].view(1, q, 1, -1)
        near = Xq.clone()
        near[..., per] = mu_p + wrap_difference(Xq[..., per] - mu_p, period)  # nearest images to mu
        ms = torch.arange(-(n_images + 1), n_images + 2, dtype=mu.dtype, device=mu.device)
        grids = torch.meshgrid(*([ms] * len(per)), indexing="ij")
        shifts = torch.zeros(ms.numel() ** len(per), d, dtype=mu.dtype, device=mu.device)
        for col, g in zip(per, grids):
            shifts[:, col] = g.reshape(-1) * period
        K = shifts.shape[0]
        Xq = (near.unsqueeze(3) - shifts.view(1, 1, 1, K, d)).reshape(b, q, n * K, d)
    bq = beta.unsqueeze(-1).expand(b, n, K).reshape(b, 1, n * K)  # b x 1 x N
    ell2 = ell.square().unsqueeze(1)  # b x 1 x d
    tot = ell2 + var.unsqueeze(0)  # b x q x d
    diff = Xq - mu.view(1, q, 1, d)
    log_c1 = 0.5 * torch.log(ell2 / tot).sum(-1, keepdim=True)  # b x q x 1
    kq = sf2.view(b, 1, 1) * torch.exp(log_c1 - 0.5 * (diff.square() / tot.unsqueeze(2)).sum(-1))
    mean = (kq * bq).sum(-1).transpose(0, 1)  # q x b
    xs = Xq / ell.view(b, 1, 1, d)
    sq = (xs.unsqueeze(3) - xs.unsqueeze(2)).square().sum(-1)  # b x q x N x N
    half = 0.5 * ell2 + var.unsqueeze(0)  # b x q x d  (Lambda/2 + Sigma)
    dbar = 0.5 * (diff.unsqueeze(3) + diff.unsqueeze(2))  # xbar - mu: b x q x N x N x d
    quad = (dbar.square() / half.view(b, q, 1, 1, d)).sum(-1)
    log_c2 = 0.5 * torch.log(0.5 * ell2 / half).sum(-1)  # b x q
    Q = sf2.square().view(b, 1, 1, 1) * torch.exp(-0.25 * sq + log_c2.view(b, q, 1, 1) - 0.5 * quad)
    e_m2 = torch.einsum("bqi,bqij,bqj->qb", bq.expand(b, q, -1), Q, bq.expand(b, q, -1))
    Qr = Q.view(b, q, n, K, n, K).sum(dim=(3, 5))  # b x q x n x n
    e_v = kxx.view(1, b) - torch.einsum("bij,bqji->qb", kinv, Qr)
    variance = (e_m2 - mean.square() + e_v).clamp_min(0.0)
    return mean, variance
