"""The product form of SE-kernel sums: ``sum_j w_j exp(a_q . b_j)`` as one matrix product.

The eq. 8 sums of :mod:`~torchgpvi.gp.moments` are written as ``exp`` of an inner product of
query-side features ``a_q`` (``3d + 1``) and support-side features ``b_j`` (centred, one block
per periodic image), so a sweep costs one batched matrix product and one ``exp`` per term:

* :class:`SupportFeatures` / :func:`support_features`: the support side, computed once per
  support set and cached by :class:`~torchgpvi.gp.factor.Factor`;
* :func:`query_features`: the query side;
* :func:`sum_exp_products` and :func:`sum_exp_products_cutoff` (terms below a bound dropped);
* :func:`image_bound` / :func:`images_needed`: how many periodic images a tolerance allows.

Used in float64 (:func:`~torchgpvi.gp.moments.uses_product_form`): in float32 the
cancellation of the expanded square costs about 1e-3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = [
    "LOG_TINY",
    "SupportFeatures",
    "cutoff_radius",
    "image_bound",
    "images_needed",
    "query_features",
    "sum_exp_products",
    "sum_exp_products_cutoff",
    "support_features",
    "wrap_difference",
]


def wrap_difference(x: torch.Tensor, period: float) -> torch.Tensor:
    return x - period * torch.floor(x / period + 0.5)


@dataclass(frozen=True)
class SupportFeatures:
    """The support side of the product form (see :func:`support_features`).

    Attributes:
        Bt: ``b x (3d + 1) x K n`` support rows ``[1, y, y^2, 1]`` per image (image-major),
            transposed and contiguous, so a query block multiplies it directly.
        center: ``b x 1 x d`` the shift of the centred coordinates (0 on periodic ones).
        images: ``K``, images per support point.
        num_data: ``n``.
    """

    Bt: torch.Tensor
    center: torch.Tensor
    images: int
    num_data: int


def support_features(
    X: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
    n_images: int = 1,
) -> SupportFeatures:
    """The support-side features of the fast path, which depend on ``X`` alone (not on the
    hyperparameters or the queries): computed once per support set and reused by every query
    (:meth:`~torchgpvi.gp.factor.Factor.support_features` caches them).

    With the periodic coordinates of queries and support wrapped to ``[-P/2, P/2)`` the raw
    difference ``mu - y`` lies in ``(-P, P/2)`` for ``y >= 0`` and in ``(-P/2, P)`` for
    ``y < 0``, so the images ``raw + m P`` with ``-M <= m <= M + 1`` (``y >= 0``), resp.
    ``-M - 1 <= m <= M`` (``y < 0``), contain the ``2M + 1`` images of the *wrapped* difference
    that define the kernel, plus one farther image that lies within the kernel's stated
    truncation bound (``2M + 2`` terms per pair and periodic coordinate). Each image term is then
    ``exp(a_q . b_i)``: a query row ``a = [-w x^2 / 2, w x, -w / 2, log c]``
    (:func:`query_features`) against a support row ``b = [1, y, y^2, 1]`` per coordinate
    (``w = 1 / (ell^2 + var)``, centred coordinates), so all terms come from one matrix product
    and one ``exp``.

    Args:
        X: ``b x n x d`` support inputs.
        periodic, period, n_images: see :func:`expected_kernel`.
    """
    b, n, d = X.shape
    per = list(periodic)
    if per:
        X = X.clone()
        X[..., per] = wrap_difference(X[..., per], period)
    center = (
        X.mean(dim=1, keepdim=True)
        if n > 0
        else torch.zeros(b, 1, d, dtype=X.dtype, device=X.device)
    )
    if per:
        center[..., per] = 0.0
    y = X - center  # b x n x d
    K = 1
    if per:
        # per support point and periodic coordinate the offsets -M - [y < 0] ... M + 1 - [y < 0]
        r = torch.arange(2 * n_images + 2, dtype=X.dtype, device=X.device)
        grids = torch.meshgrid(*([r] * len(per)), indexing="ij")
        K = grids[0].numel()
        offsets = torch.zeros(K, d, dtype=X.dtype, device=X.device)
        for col, g in zip(per, grids):
            offsets[:, col] = g.reshape(-1) - n_images
        base = torch.zeros_like(y)
        base[..., per] = -(y[..., per] < 0).to(y.dtype)
        m = base.unsqueeze(1) + offsets.view(1, K, 1, d)  # b x K x n x d image index
        y = (y.unsqueeze(1) - period * m).reshape(b, K * n, d)
    ones = torch.ones_like(y[..., :1])
    B = torch.cat([ones.expand_as(y), y, y.square(), ones], dim=-1)  # b x K n x (3d + 1)
    return SupportFeatures(B.transpose(-1, -2).contiguous(), center, K, n)


def query_features(
    mu: torch.Tensor,
    var: torch.Tensor | None,
    features: SupportFeatures,
    ell: torch.Tensor,
    sf2: torch.Tensor,
    periodic: tuple[int, ...] = (),
    period: float = 2 * math.pi,
) -> torch.Tensor:
    """The query rows ``a = [-w x^2 / 2, w x, -w / 2, log c]`` of the fast path (see
    :func:`support_features`): ``q x d`` queries (``var``: ``q x d`` or ``None``), ``b x d``
    lengthscales and ``b`` signal variances -> ``b x q x (3d + 1)``."""
    b = features.center.shape[0]
    q, d = mu.shape
    ell2 = ell.square().unsqueeze(1)  # b x 1 x d
    w = (1.0 / ell2).expand(b, q, d) if var is None else 1.0 / (ell2 + var.unsqueeze(0))
    log_c = torch.log(sf2).view(b, 1, 1).expand(b, q, 1)
    if var is not None:
        log_c = log_c + 0.5 * torch.log(ell2 * w).sum(-1, keepdim=True)
    if periodic:
        per = list(periodic)
        mu = mu.clone()
        mu[:, per] = wrap_difference(mu[:, per], period)
    x = mu.unsqueeze(0) - features.center  # b x q x d
    return torch.cat([-0.5 * w * x.square(), w * x, -0.5 * w, log_c], dim=-1)


def image_bound(scale2: float, period: float, n_images: int) -> float:
    """Upper bound on the periodic images a kernel with ``n_images = M`` leaves out, for one
    periodic coordinate whose squared width is at most ``scale2`` (``ell^2 + var``).

    With the wrapped difference ``|delta| <= P / 2`` the images left out are ``delta + m P`` with
    ``|m| > M``, at distance ``>= (|m| - 1/2) P``; their summed weight
    ``sum_{|m| > M} exp(-(delta + m P)^2 / (2 scale2))`` is at most

        2 exp(-((M + 1/2) P)^2 / (2 scale2)) / (1 - exp(-(M + 1) P^2 / scale2))

    (the terms fall at least geometrically). The per-coordinate factor that is kept is at most
    ``1 + bound``, and every other factor of the SE kernel (and ``|Lambda^-1 Sigma + I|^-1/2``)
    is at most 1, so each support point's ``E[k]`` changes by at most ``sf2`` times the bound.

    Args:
        scale2: the largest ``ell_p^2 + var_p`` of the queries (> 0).
        period: ``P``.
        n_images: ``M >= 0``.

    Returns:
        the bound (a Python float; 0.0 where it underflows).
    """
    h = 0.5 / scale2
    head = math.exp(-h * ((n_images + 0.5) * period) ** 2)
    ratio = math.exp(-2.0 * h * (n_images + 1) * period**2)
    return 2.0 * head / (1.0 - ratio) if ratio < 1.0 else math.inf


def images_needed(
    scale2: list[float] | tuple[float, ...], period: float, tolerance: float, n_max: int
) -> int:
    """The fewest images ``M <= n_max`` per side for which the images left out weigh at most
    ``tolerance`` (relative to ``sf2``) in every periodic coordinate together.

    For ``c`` periodic coordinates with bounds ``B_p`` (:func:`image_bound`) the change of
    ``E[k]`` is at most ``sf2 (prod_p (1 + B_p + B_p) - prod_p (1 + B_p))``, which is at most
    ``sf2 2^c max_p B_p`` for ``B_p <= 1``; that is what is held below ``tolerance``. The
    expected mean ``sum_i beta_i E[k(x, x_i)]`` then changes by at most
    ``tolerance sf2 ||beta||_1``.

    Args:
        scale2: per periodic coordinate the largest ``ell_p^2 + var_p``.
        period: ``P``.
        tolerance: the bound, relative to ``sf2`` (0: always ``n_max``).
        n_max: the kernel's own ``M`` (never more images than the exact kernel has).
    """
    if tolerance <= 0.0 or not scale2:
        return n_max
    c = len(scale2)
    for m in range(n_max):
        worst = max(image_bound(s2, period, m) for s2 in scale2)
        if worst <= 1.0 and 2.0**c * worst <= tolerance:
            return m
    return n_max


# Exponents below this are clamped: exp() of them would be a subnormal number or underflow,
# both of which take a slow path (measured 20-50x slower on this CPU); exp(-700) = 1e-304.
LOG_TINY = -700.0


def sum_exp_products(A: torch.Tensor, Bt: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``exp(A @ Bt) @ w`` without autograd, in row blocks through one reused buffer.

    Args:
        A: ``b x q x r``; Bt: ``b x r x N``; w: ``b x N x c`` (``c`` weight columns).

    Returns:
        ``b x q x c``.
    """
    b, q, _ = A.shape
    N = Bt.shape[-1]
    rows = max(16, min(q, (1 << 18) // max(1, b * N)))  # a block of about 2 MB in float64
    out = A.new_empty(b, q, w.shape[-1])
    buf = A.new_empty(b, rows, N)
    for i in range(0, q, rows):
        j = min(q, i + rows)
        e = buf[:, : j - i]
        torch.matmul(A[:, i:j], Bt, out=e)
        e.clamp_min_(LOG_TINY).exp_()
        out[:, i:j] = torch.matmul(e, w)
    return out


def cutoff_radius(cutoff: float, scale2: torch.Tensor) -> torch.Tensor:
    """The distance beyond which a term ``exp(-(x - y)^2 / (2 scale2))`` of one coordinate is
    below ``cutoff``: ``sqrt(2 ln(1 / cutoff) scale2)`` (``scale2 = ell^2 + var``)."""
    return torch.sqrt(2.0 * math.log(1.0 / cutoff) * scale2)


def sum_exp_products_cutoff(
    A: torch.Tensor, Bt: torch.Tensor, w: torch.Tensor, cutoff: float, rows: int = 256
) -> tuple[torch.Tensor, int]:
    """``exp(A @ Bt) @ w`` of the product form (:func:`support_features`,
    :func:`query_features`) without the terms a per-term cutoff drops.

    The queries are sorted along one coordinate ``k`` (the one whose support spread is widest
    against its narrowest kernel width) and the support columns (points and periodic images)
    likewise. A block of ``rows`` consecutive queries, spanning ``[lo, hi]`` in ``k`` with
    largest ``scale2 = 1 / w_k``, meets only the columns within :func:`cutoff_radius` of that
    span: every other term has ``exp(-w_k (x_k - y_k)^2 / 2) <= cutoff`` in coordinate ``k``,
    and the other factors of a term are at most ``c = exp(log c)`` (the query's ``sf2'``). So
    each query's result moves by at most ``cutoff x c x sum |w_j|`` over the dropped columns,
    at most ``cutoff x sf2 x K x ||beta||_1`` for ``K`` images per support point. No autograd;
    the block bounds are read to the host (meant for the CPU, where that costs nothing).

    Args:
        A: ``b x q x (3d + 1)`` query rows; Bt: ``b x (3d + 1) x N`` support columns;
            w: ``b x N x 1`` column weights.
        cutoff: the per-term bound, in ``(0, 1)``.
        rows: queries per block.

    Returns:
        ``(b x q result, terms computed)``.
    """
    b, q, r = A.shape
    d = (r - 1) // 3
    out = A.new_zeros(b, q)
    computed = 0
    for o in range(b):
        a, bt, wv = A[o], Bt[o], w[o, :, 0]
        wk = -2.0 * a[:, 2 * d : 3 * d]  # q x d: 1 / (ell^2 + var)
        xk = a[:, d : 2 * d] / wk  # q x d: the centred (wrapped) query coordinates
        yk = bt[d : 2 * d]  # d x N: the support columns' coordinates
        span = (yk.amax(1) - yk.amin(1)) * wk.amin(0).sqrt()
        k = int(span.argmax())
        oq = torch.argsort(xk[:, k])
        oy = torch.argsort(yk[k])
        xs, ys = xk[oq, k], yk[k, oy].contiguous()
        a_s, bt_s, w_s = a[oq], bt[:, oy], wv[oy]
        s2 = 1.0 / wk[oq, k]
        nb = -(-q // rows)
        pad = nb * rows - q
        lo = xs[::rows]
        hi = torch.cat([xs, xs[-1:].expand(pad)]).view(nb, rows)[:, -1]
        s2max = torch.cat([s2, s2[-1:].expand(pad)]).view(nb, rows).amax(1)
        rad = cutoff_radius(cutoff, s2max) * (1.0 + 1e-9) + 1e-12  # round-off margin
        start = torch.searchsorted(ys, lo - rad).tolist()
        stop = torch.searchsorted(ys, hi + rad, right=True).tolist()
        res = a.new_zeros(q)
        for i in range(nb):
            i0, i1, j0, j1 = i * rows, min(q, (i + 1) * rows), start[i], stop[i]
            if j1 <= j0:
                continue
            e = torch.matmul(a_s[i0:i1], bt_s[:, j0:j1])
            e.clamp_min_(LOG_TINY).exp_()
            res[i0:i1] = torch.mv(e, w_s[j0:j1])
            computed += (i1 - i0) * (j1 - j0)
        out[o, oq] = res
    return out, computed
