"""The factorisation of a GP's noisy kernel matrix, and its online algebra.

A :class:`Factor` is everything a posterior needs, as plain tensors: the support inputs, the
lower Cholesky factor ``L`` of ``K + sigma_n^2 I`` (per output), the weights
``alpha = (K + sigma_n^2 I)^-1 y`` and the hyperparameters it was computed with. It is immutable:
each change of the GP makes a new one, in the cheapest way the change allows:

* :meth:`Factor.factorize`: from scratch, ``O(k n^3)``;
* :meth:`Factor.appended`: ``m`` points appended, the block Cholesky extension in ``O(k n^2 m)``;
* :meth:`Factor.dropped_first`: the ``r`` oldest points removed: the factor of their complement
  is the Cholesky factor of ``L[r:] L[r:]^T`` (the kernel is not evaluated again);
* :meth:`Factor.removed`: any points removed: the factor of the rest is the Cholesky factor of
  ``L[keep] L[keep]^T``, of which only the block after the first removed position is computed;
* :meth:`Factor.retargeted`: new targets, ``alpha`` re-solved with the same ``L`` in ``O(k n^2)``.

:attr:`Factor.generation` is new for every factorisation from scratch and kept by the other
three, so a cache of query-side quantities (:class:`~torchgpvi.gp.FixedQueries`) knows that the
hyperparameters did not change since it last looked.

Shapes: ``k`` outputs, ``n`` support points, ``d`` input dimensions, ``q`` queries.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import torch

from torchgpvi.gp import moments
from torchgpvi.gp.linalg import cho_solve, cholesky_append, cholesky_with_jitter, chunked
from torchgpvi.utils import wrap_periodic

__all__ = ["ActionGrid", "Factor"]

_GENERATION = itertools.count()


@dataclass(frozen=True)
class ActionGrid:
    """What a GP on inputs ``(s, a)`` needs to predict at ``(s, a_j)`` for a fixed grid of ``p``
    actions and any one state ``s`` (:meth:`Factor.action_grid`, :meth:`Factor.at_actions`).

    The SE kernel's exponent is a sum over input coordinates, so its action part is computed
    once per factor and grid, and each state adds its own ``1 x K n`` part.

    Attributes:
        actions: ``p x da`` the grid (held: the memo is keyed by its identity).
        act_exponent: ``k x p x K n`` the action part of the product form's exponent.
        Bt_state: ``k x 3d x K n`` the support features' state rows.
        center: ``k x d`` the support features' centre (state part).
        inv_ell2: ``k x d`` ``1 / ell^2`` of the state coordinates.
    """

    actions: torch.Tensor
    act_exponent: torch.Tensor
    Bt_state: torch.Tensor
    center: torch.Tensor
    inv_ell2: torch.Tensor


@dataclass(frozen=True)
class Factor:
    """The Cholesky factorisation of ``K + sigma_n^2 I`` for ``k`` outputs on ``n`` points.

    Attributes:
        L: ``k x n x n`` lower Cholesky factor of ``K + sigma_n^2 I`` (plus ``jitter`` I).
        alpha: ``k x n`` weights ``(K + sigma_n^2 I)^-1 y``.
        X: ``k x n x d`` support inputs (usually an expanded view of one ``n x d`` tensor).
        lengthscale: ``k x d`` lengthscales ``ell``.
        outputscale: ``k`` signal variances ``sigma_f^2``.
        noise: ``k`` noise variances ``sigma_n^2``.
        prior_var: ``k`` prior variances ``k(x, x)`` (``sigma_f^2`` times the periodic images'
            weight at zero difference).
        jitter: absolute jitter the factorisation needed (0.0 if none).
        generation: new for each factorisation from scratch, kept by appends, evictions and new
            targets (same hyperparameters).
        periodic: indices of periodic input coordinates; period: their period; n_images: ``M``.
        key: the owner's cache key (what the factor was computed for); not compared.
    """

    L: torch.Tensor
    alpha: torch.Tensor
    X: torch.Tensor
    lengthscale: torch.Tensor
    outputscale: torch.Tensor
    noise: torch.Tensor
    prior_var: torch.Tensor
    jitter: float
    generation: int
    periodic: tuple[int, ...] = ()
    period: float = 2 * math.pi
    n_images: int = 1
    key: tuple = field(default=(), compare=False)
    _memo: dict = field(init=False, default_factory=dict, compare=False, repr=False)
    # what depends on the hyperparameters alone: shared by every factor of one generation
    _hyper_memo: dict = field(default_factory=dict, compare=False, repr=False)

    # ------------------------------------------------------------ properties
    @property
    def num_data(self) -> int:
        """``n``."""
        return int(self.L.shape[-1])

    @property
    def num_outputs(self) -> int:
        """``k``."""
        return int(self.L.shape[0])

    @property
    def kernel_kwargs(self) -> dict[str, object]:
        """The periodic-coordinate keywords of the :mod:`~torchgpvi.gp.moments` functions."""
        return {"periodic": self.periodic, "period": self.period, "n_images": self.n_images}

    # ------------------------------------------------------------ building
    @classmethod
    def factorize(
        cls,
        K: torch.Tensor | None,
        targets: torch.Tensor,
        X: torch.Tensor,
        lengthscale: torch.Tensor,
        outputscale: torch.Tensor,
        noise: torch.Tensor,
        *,
        periodic: tuple[int, ...] = (),
        period: float = 2 * math.pi,
        n_images: int = 1,
        key: tuple = (),
    ) -> Factor:
        """Factorise from scratch (a new :attr:`generation`).

        Args:
            K: ``k x n x n`` noisy kernel matrix ``K + sigma_n^2 I``; ``None`` when ``n = 0``.
            targets: ``k x n``; X: ``k x n x d``.
            lengthscale: ``k x d``; outputscale: ``k``; noise: ``k``.
            periodic, period, n_images: the kernel's periodic coordinates.
            key: the owner's cache key.

        Raises:
            NumericalError: if ``K`` is not positive definite even with jitter.
        """
        k = targets.shape[0]
        if K is not None and targets.shape[-1] > 0:
            L, jitter = cholesky_with_jitter(K)
            alpha = cho_solve(L, targets.unsqueeze(-1)).squeeze(-1)
        else:
            L = torch.zeros(k, 0, 0, dtype=targets.dtype, device=targets.device)
            alpha, jitter = targets, 0.0
        prior_var = moments.periodic_kxx(
            lengthscale, outputscale, periodic=periodic, period=period, n_images=n_images
        )
        return cls(
            L,
            alpha,
            X,
            lengthscale,
            outputscale,
            noise,
            prior_var,
            jitter,
            next(_GENERATION),
            periodic,
            period,
            n_images,
            key,
        )

    def appended(
        self, B: torch.Tensor, C: torch.Tensor, X: torch.Tensor, targets: torch.Tensor, key: tuple
    ) -> Factor:
        """The factor with ``m`` points appended (block Cholesky, ``O(k n^2 m)``).

        Args:
            B: ``k x n x m`` kernel between the old and the new points.
            C: ``k x m x m`` kernel of the new points (noise-free; the noise is added here).
            X: ``k x (n + m) x d`` all support inputs; targets: ``k x (n + m)``.
            key: the owner's new cache key.
        """
        k, m = C.shape[0], C.shape[-1]
        C = C + self.noise.view(k, 1, 1) * torch.eye(m, dtype=C.dtype, device=C.device)
        L, jitter = cholesky_append(self.L, B, C)
        return self._with(L, max(self.jitter, jitter), X, targets, key)

    def dropped_first(self, r: int, X: torch.Tensor, targets: torch.Tensor, key: tuple) -> Factor:
        """The factor without the ``r`` oldest points (``0 < r < n``), from ``L`` alone.

        Args:
            r: points removed from the front.
            X: ``k x (n - r) x d`` the remaining inputs; targets: ``k x (n - r)``.
            key: the owner's new cache key.
        """
        Lr = self.L[:, r:, :]  # k x (n - r) x n
        A = torch.matmul(Lr, Lr.transpose(-1, -2))
        L, jitter = cholesky_with_jitter(0.5 * (A + A.transpose(-1, -2)))
        alpha = cho_solve(L, targets.unsqueeze(-1)).squeeze(-1)
        return replace(self, L=L, alpha=alpha, X=X, jitter=jitter, key=key)

    def removed(
        self, keep: torch.Tensor, first: int, X: torch.Tensor, targets: torch.Tensor, key: tuple
    ) -> Factor:
        """The factor without some points (at least one kept), from ``L`` alone.

        ``A[keep, keep] = L[keep] L[keep]^T``. Rows before the first removed position ``i0`` are
        unchanged, and so are the first ``i0`` columns of the kept rows; the kept rows ``t``
        after ``i0`` need ``chol(L[t, i0:] L[t, i0:]^T)`` (``O(k (n - i0)^3)``).

        Args:
            keep: ``n_keep`` kept positions, ascending (``long``, on the factor's device).
            first: ``i0``, the first removed position.
            X: ``k x n_keep x d`` the remaining inputs; targets: ``k x n_keep``.
            key: the owner's new cache key.
        """
        k, n_keep = self.L.shape[0], int(keep.shape[0])
        T = self.L[:, keep[first:], first:]  # k x (n_keep - i0) x (n - i0)
        A = torch.matmul(T, T.transpose(-1, -2))
        L22, jitter = cholesky_with_jitter(0.5 * (A + A.transpose(-1, -2)))
        L = self.L.new_zeros(k, n_keep, n_keep)
        L[:, :first, :first] = self.L[:, :first, :first]
        L[:, first:, :first] = self.L[:, keep[first:], :first]
        L[:, first:, first:] = L22
        return self._with(L, max(self.jitter, jitter), X, targets, key)

    def retargeted(self, X: torch.Tensor, targets: torch.Tensor, key: tuple) -> Factor:
        """The same factor with new targets ``k x n`` (``alpha`` re-solved, ``O(k n^2)``); the
        inputs are the same, so the cached :meth:`support_features` carry over."""
        out = self._with(self.L, self.jitter, X, targets, key)
        out._memo.update(self._memo)
        return out

    def support_features(self, n_images: int | None = None) -> moments.SupportFeatures:
        """:func:`~torchgpvi.gp.moments.support_features` of :attr:`X`, computed on first use
        and kept (a factor is immutable; the features depend on the inputs alone, so new targets
        keep them). Shared by every prediction from this factor, ``act``'s included.

        Args:
            n_images: images per side (default :attr:`n_images`; fewer: see
                :meth:`images_needed`).
        """
        m = self.n_images if n_images is None else n_images
        if self.X.requires_grad:  # differentiated w.r.t. the inputs: not cached
            return moments.support_features(self.X, self.periodic, self.period, m)
        f = self._memo.get(("features", m))
        if f is None:
            with torch.no_grad():
                f = moments.support_features(self.X, self.periodic, self.period, m)
            self._memo[("features", m)] = f
        return f

    def images_needed(self, var_bound: tuple[float, ...], tolerance: float) -> int:
        """The fewest periodic images per side (``<= n_images``) whose omission changes each
        ``E[k]`` by at most ``tolerance x sf2`` (:func:`~torchgpvi.gp.moments.images_needed`)
        for queries whose variance is at most ``var_bound`` (``d``, per input coordinate).

        The lengthscales are read to the host once per :attr:`generation` (one sync then) and
        kept by appends, evictions and new targets; the rest is arithmetic on the host.
        """
        if not self.periodic or tolerance <= 0.0:
            return self.n_images
        ell2 = self._hyper_memo.get("ell2")
        if ell2 is None:
            ell2 = self.lengthscale.detach().square().amax(0).tolist()  # the widest output
            self._hyper_memo["ell2"] = ell2
        scale2 = [ell2[p] + var_bound[p] for p in self.periodic]
        return moments.images_needed(scale2, self.period, tolerance, self.n_images)

    def _with(
        self, L: torch.Tensor, jitter: float, X: torch.Tensor, targets: torch.Tensor, key: tuple
    ) -> Factor:
        alpha = cho_solve(L, targets.unsqueeze(-1)).squeeze(-1) if targets.shape[-1] else targets
        return replace(self, L=L, alpha=alpha, X=X, jitter=jitter, key=key)

    # ------------------------------------------------------------ algebra
    def solve(self, rhs: torch.Tensor) -> torch.Tensor:
        """``(K + sigma_n^2 I)^-1 rhs`` per output: ``k x n x r`` (or ``n x r``) -> same shape."""
        return cho_solve(self.L, rhs)

    def cross_kernel(self, x: torch.Tensor, start: int = 0) -> torch.Tensor:
        """``k(x, X[start:])``: ``q x d`` -> ``k x q x (n - start)``."""
        if start == 0:
            return moments.se_cross_kernel(
                x,
                self.X,
                self.lengthscale,
                self.outputscale,
                **self.kernel_kwargs,
                features=self._features(x),
            )
        return moments.se_cross_kernel(
            x, self.X[:, start:], self.lengthscale, self.outputscale, **self.kernel_kwargs
        )

    def _features(self, x: torch.Tensor) -> moments.SupportFeatures | None:
        """The cached support features where the fast path will use them (float64)."""
        return self.support_features() if moments.uses_product_form(x) else None

    def expected_mean(
        self,
        mu: torch.Tensor,
        var: torch.Tensor,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """``E_{x ~ N(mu, diag var)}[m(x)]`` (eq. 8): ``q x d``, ``q x d`` -> ``q x k``; the
        product form with the cached support features in float64, chunked otherwise.
        ``n_images``: periodic images per side (default :attr:`n_images`); ``cutoff``: see
        :func:`~torchgpvi.gp.moments.sum_exp_products_cutoff` (``0``: every term)."""
        per = self.kernel_kwargs
        if n_images is not None:
            per = {**per, "n_images": n_images}
        args = (self.X, self.alpha, self.lengthscale, self.outputscale)
        if moments.uses_product_form(mu):  # blocks its own temporaries
            f = self.support_features(per["n_images"])  # type: ignore[arg-type]
            return moments.expected_mean(mu, var, *args, **per, features=f, cutoff=cutoff)
        (out,) = chunked(lambda ms, vs: (moments.expected_mean(ms, vs, *args, **per),), mu, var)
        return out

    def expected_columns(
        self,
        mu: torch.Tensor,
        var: torch.Tensor | None,
        B: torch.Tensor,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """``E[k(x, X)] B`` for ``x ~ N(mu, diag var)``: ``q x d`` moments and ``k x n x c``
        columns -> ``q x k x c`` (:func:`~torchgpvi.gp.moments.expected_mean_columns`: several
        weightings of one set of kernel terms; ``var=None``: at ``mu``)."""
        per = self.kernel_kwargs
        if n_images is not None:
            per = {**per, "n_images": n_images}
        f = self.support_features(per["n_images"]) if moments.uses_product_form(mu) else None  # type: ignore[arg-type]
        return moments.expected_mean_columns(
            mu, var, self.X, B, self.lengthscale, self.outputscale, **per, features=f, cutoff=cutoff
        )

    def action_grid(self, actions: torch.Tensor) -> ActionGrid:
        """The :class:`ActionGrid` of ``p x da`` ``actions`` for this factor of a GP on
        ``(s, a)`` inputs (the last ``da`` coordinates), computed on first use and kept while
        the same ``actions`` tensor is passed (float64, the product form)."""
        grid = self._memo.get("action_grid")
        if grid is not None and grid.actions is actions:
            return grid
        with torch.no_grad():
            F = self.support_features()
            p, da = actions.shape
            D = F.center.shape[-1]
            d = D - da
            z = torch.cat([actions.new_zeros(p, d), actions], dim=-1)
            A = moments.query_features(
                z, None, F, self.lengthscale, self.outputscale, self.periodic, self.period
            )  # k x p x (3D + 1)
            cols = [j + D * blk for blk in range(3) for j in range(d)]  # the state's columns
            A[..., cols] = 0.0
            grid = ActionGrid(
                actions=actions,
                act_exponent=torch.matmul(A, F.Bt),
                Bt_state=F.Bt[:, cols, :].contiguous(),
                center=F.center[:, 0, :d],
                inv_ell2=1.0 / self.lengthscale[:, :d].square(),
            )
        self._memo["action_grid"] = grid
        return grid

    def at_actions(
        self, state: torch.Tensor, grid: ActionGrid, periodic: tuple[int, ...]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and latent variance at the ``p`` inputs ``(state, a_j)`` of ``grid``
        (``state``: ``d``; ``periodic``: its angle coordinates) -> ``k x p`` each; the same
        numbers as :meth:`posterior` to round-off, in about 20 tensor operations."""
        s = wrap_periodic(state, periodic, self.period) if periodic else state
        x = s.unsqueeze(0) - grid.center  # k x d
        w = grid.inv_ell2
        a_s = torch.cat([-0.5 * w * x.square(), w * x, -0.5 * w], dim=-1)  # k x 3d
        e = torch.matmul(a_s.unsqueeze(1), grid.Bt_state)  # k x 1 x K n
        E = (grid.act_exponent + e).clamp_min_(moments.LOG_TINY).exp_()  # k x p x K n
        k, p = E.shape[0], E.shape[1]
        ks = E.view(k, p, -1, self.num_data).sum(2) if E.shape[-1] != self.num_data else E
        mean = torch.matmul(ks, self.alpha.unsqueeze(-1)).squeeze(-1)  # k x p
        v = torch.linalg.solve_triangular(self.L, ks.transpose(-1, -2), upper=False)
        latent = (self.prior_var.view(k, 1) - v.square().sum(-2)).clamp_min(0.0)  # k x p
        return mean, latent

    def expected_kernel(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``E_{x ~ N(mu, diag var)}[k(x, X)]`` (eq. 8): ``q x d``, ``q x d`` -> ``k x q x n``."""
        return moments.expected_kernel(
            mu,
            var,
            self.X,
            self.lengthscale,
            self.outputscale,
            **self.kernel_kwargs,
            features=self._features(mu),
        )

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and latent variance at ``q x d`` queries: ``q x k`` each (eq. 5-6)."""
        q, n = x.shape[0], self.num_data
        ks = self.cross_kernel(x)  # k x q x n
        mean = torch.matmul(ks, self.alpha.unsqueeze(-1)).squeeze(-1).transpose(0, 1)
        if n:
            v = torch.linalg.solve_triangular(self.L, ks.transpose(-1, -2), upper=False)
            var = self.prior_var.view(-1, 1) - v.square().sum(-2)  # k x q
        else:
            var = self.prior_var.view(-1, 1).expand(-1, q)
        return mean, var.transpose(0, 1).clamp_min(0.0)

    def latent_variance(self, ks: torch.Tensor) -> torch.Tensor:
        """Latent variance ``k x q`` of queries whose cross-covariance is ``ks`` (``k x q x n``)."""
        var = self.prior_var.view(-1, 1).expand(ks.shape[0], ks.shape[1]).clone()
        if ks.shape[-1]:
            v = torch.linalg.solve_triangular(self.L, ks.transpose(-1, -2), upper=False)
            var -= v.square().sum(-2)
        return var
