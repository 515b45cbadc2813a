"""Repeated predictions of one GP at one slowly changing set of query points.

A value sweep asks the dynamics GP, at every step, for the same ``q`` inputs (every support
state with every action) while the GP changes a little: new targets (eq. 9 projections), an
appended point, the oldest point evicted or any point removed. :class:`FixedQueries` keeps
the cross-covariance ``k(x, X)`` (``k x q x n``) and the latent variance (``k x q``) for the
GP's current support set and updates them instead of recomputing. It learns what changed from
the GP's change events (:mod:`~torchgpvi.gp.events`), never by comparing contents.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchgpvi import _validation as V
from torchgpvi import settings
from torchgpvi.errors import InputValidationError
from torchgpvi.gp.events import Change, SupportTrail
from torchgpvi.gp.exact import GaussianProcess
from torchgpvi.gp.factor import Factor
from torchgpvi.gp.inputs import as_indices
from torchgpvi.gp.linalg import cho_solve, chunked

__all__ = ["FixedQueries"]


class FixedQueries:
    """Cached predictions of ``gp`` at ``q`` query points that change only at the ends.

    A call costs

    * one matrix product, ``O(k q n)``, when only the targets changed;
    * ``O(k q n m + k n^2 m)`` when ``m`` support points were appended: with
      ``L_new = [[L, 0], [L_21, L_22]]``, ``G = L^-T L_21^T = K^-1 B`` and
      ``R = k(x, X_new) - k(x, X) G``, the variance drops by the column sums of
      ``(L_22^-1 R^T)^2``;
    * ``O(k q n r + k n^2 r)`` when ``r`` cached points were evicted or removed (same
      hyperparameters): with the *old* ``K``, the columns ``E_S`` of the identity at the
      removed positions ``S``, ``W = K^-1 E_S`` and ``Z = k(x, X) W``, the variance grows by
      ``diag(Z W_SS^-1 Z^T)`` (the posterior without those points); the oldest ones shift a
      window, others compact the columns after the first removed one (``O(k q n)``);
    * a recomputation, ``O(k q n^2)``, after anything else (new hyperparameters, replaced data,
      a factor that needed jitter, or every ``refresh_every`` updates, against drift).

    Appends, evictions and removals between two calls compose (:class:`~torchgpvi.gp.events.
    SupportTrail`); points appended since and removed again cost nothing. Queries can be
    appended (:meth:`append_queries`, ``O(k r n^2)`` for ``r`` new ones), dropped from the front
    (:meth:`drop_queries`, free) or anywhere (:meth:`remove_queries`, ``O(k q n)``). Results equal
    :meth:`GaussianProcess.predict` at the same inputs (to round-off). The cache uses at most
    ``settings.fixed_query_cache_mb`` megabytes; above that every call recomputes in blocks, as
    ``predict`` does. No gradients flow through it (use ``predict`` for those).

    Args:
        gp: the GP (its change events are followed from now on).
        x: ``q x d`` query inputs (copied).
        refresh_every: incremental updates after which everything is recomputed.

    Attributes:
        recomputed, extended, evicted, removed, reused: how often each kind of update ran
            (``evicted``: the oldest cached points went; ``removed``: others; for tests and
            benchmarks).
    """

    def __init__(self, gp: GaussianProcess, x: torch.Tensor, refresh_every: int = 500) -> None:
        xq, _ = gp.check_inputs(x, "x")
        self.gp = gp
        self.refresh_every = V.check_int(refresh_every, "refresh_every", minimum=1)
        self._x = xq.detach().clone()  # qcap x d buffer; queries are rows [q0, q0 + q)
        self._q0, self._q = 0, xq.shape[0]
        self._c: Factor | None = None  # the GP factor the cache matches
        self._n = 0  # support points the cache matches
        self._s0 = 0  # support columns are [s0, s0 + n) of the buffer
        self._ks: torch.Tensor | None = None  # k x qcap x ncap
        self._var: torch.Tensor | None = None  # k x qcap
        self._updates = 0
        # what the GP reported since the cache last matched it
        self._trail = SupportTrail(0)
        self._stale = False
        self.recomputed = 0
        self.extended = 0
        self.evicted = 0
        self.removed = 0
        self.reused = 0
        gp.add_listener(self._on_change)

    @property
    def x(self) -> torch.Tensor:
        """``q x d`` the current queries (a view)."""
        return self._x[self._q0 : self._q0 + self._q]

    @property
    def num_queries(self) -> int:
        """``q``."""
        return self._q

    # ---------------------------------------------------------------- events
    def _on_change(self, change: Change) -> None:
        # an eviction reaching points appended since, or a reset, makes the trail stale
        self._trail.follow(change)
        if change.kind == "hyperparameters":
            self._stale = True

    def _clear_pending(self) -> None:
        self._trail = SupportTrail(self._n)
        self._stale = False

    # ------------------------------------------------------------- updates
    def _fits(self, q: int, n: int) -> bool:
        nbytes = self.gp.num_outputs * q * (n + 1) * self._x.element_size()
        return nbytes <= settings.fixed_query_cache_mb.value() * 2**20

    def _qs(self) -> slice:
        return slice(self._q0, self._q0 + self._q)

    def _ns(self) -> slice:
        return slice(self._s0, self._s0 + self._n)

    def _recompute(self, c: Factor) -> None:
        gp, n = self.gp, self.gp.num_data
        k, q = gp.num_outputs, self._q
        self._ks = self._var = None
        self._c, self._n = c, n
        self._clear_pending()
        self._x, self._q0, self._s0, self._updates = self.x.clone(), 0, 0, 0
        if not self._fits(q, n):
            return
        ks = self._x.new_empty(k, q, max(8, int(1.25 * n)))
        var = self._x.new_empty(k, q)
        size = settings.query_chunk_size.value()
        for i in range(0, q, size):
            j = min(q, i + size)
            kb = c.cross_kernel(self._x[i:j])  # k x b x n
            ks[:, i:j, :n] = kb
            var[:, i:j] = c.latent_variance(kb)
        self._ks, self._var = ks, var
        self.recomputed += 1

    def _room(self, m: int) -> None:
        """Make room for ``m`` more support columns after the current ones."""
        assert self._ks is not None
        n, ncap = self._n, self._ks.shape[-1]
        if self._s0 + n + m <= ncap:
            return
        new_cap = max(n + m, int(1.25 * (n + m)), ncap if n + m <= ncap // 2 else 0)
        qs, ns = self._qs(), self._ns()
        ks = self._x.new_empty(self.gp.num_outputs, self._x.shape[0], new_cap)
        ks[:, qs, :n] = self._ks[:, qs, ns]
        self._ks, self._s0 = ks, 0

    def _evict(self, c_old: Factor, r: int) -> None:
        """Forget the ``r`` oldest support points (old factor ``c_old``)."""
        assert self._ks is not None and self._var is not None
        n = self._n
        k = self.gp.num_outputs
        qs, ns = self._qs(), self._ns()
        E = torch.zeros(k, n, r, dtype=self._x.dtype, device=self._x.device)
        E[:, :r, :] = torch.eye(r, dtype=self._x.dtype, device=self._x.device)
        W = cho_solve(c_old.L, E)  # k x n x r
        Z = torch.matmul(self._ks[:, qs, ns], W)  # k x q x r
        Lw = torch.linalg.cholesky(W[:, :r, :])  # W_rr is s.p.d. (a block of K^-1)
        Y = torch.linalg.solve_triangular(Lw, Z.transpose(-1, -2), upper=False)  # k x r x q
        self._var[:, qs] += Y.square().sum(-2)
        self._s0 += r
        self._n -= r
        self.evicted += 1

    def _remove(self, c_old: Factor, gone: torch.Tensor, kept: torch.Tensor) -> None:
        """Forget the cached support points at positions ``gone`` (``r``, CPU, ascending; the
        ``kept`` ones stay in order), with the old factor ``c_old``."""
        assert self._ks is not None and self._var is not None
        n, r, s0 = self._n, int(gone.shape[0]), self._s0
        dev, i0 = self._x.device, int(gone[0])
        k, qs = self.gp.num_outputs, self._qs()
        S = gone.to(dev)
        E = torch.zeros(k, n, r, dtype=self._x.dtype, device=dev)
        E[:, S, torch.arange(r, device=dev)] = 1.0
        W = cho_solve(c_old.L, E)  # k x n x r
        Z = torch.matmul(self._ks[:, qs, s0 : s0 + n], W)  # k x q x r
        Lw = torch.linalg.cholesky(W[:, S, :])  # W_SS is s.p.d. (a block of K^-1)
        Y = torch.linalg.solve_triangular(Lw, Z.transpose(-1, -2), upper=False)  # k x r x q
        self._var[:, qs] += Y.square().sum(-2)
        tail = kept[i0:].to(dev) + s0  # kept columns after the first removed one
        self._ks[:, qs, s0 + i0 : s0 + n - r] = self._ks[:, qs][:, :, tail]
        self._n -= r
        self.removed += 1

    def _extend(self, c: Factor) -> None:
        """Append the GP's support points after the cached ones (``c``: the new factor)."""
        assert self._ks is not None and self._var is not None
        n0, n = self._n, self.gp.num_data
        m = n - n0
        self._room(m)
        qs = self._qs()
        k_new = c.cross_kernel(self.x, start=n0)  # k x q x m
        if n0:
            G = torch.linalg.solve_triangular(
                c.L[:, :n0, :n0].transpose(-1, -2), c.L[:, n0:n, :n0].transpose(-1, -2), upper=True
            )  # k x n0 x m, = K^-1 B
            R = k_new - torch.matmul(self._ks[:, qs, self._ns()], G)
        else:
            R = k_new
        Y = torch.linalg.solve_triangular(c.L[:, n0:n, n0:n], R.transpose(-1, -2), upper=False)
        self._var[:, qs] -= Y.square().sum(-2)
        self._ks[:, qs, self._s0 + n0 : self._s0 + n] = k_new
        self._n = n
        self.extended += 1

    @staticmethod
    def _exact_downdate(a: Factor, b: Factor) -> bool:
        """Whether the posterior without removed points follows from ``a`` exactly: ``b`` has
        ``a``'s :attr:`~Factor.generation` (the same hyperparameters: checked by the caller,
        never by comparing contents) and neither factor needed jitter."""
        return a.jitter == 0.0 and b.jitter == 0.0

    def _sync_factor(self) -> Factor:
        """Bring the cache up to the GP's current factor, as the pending events allow."""
        c = self.gp.factor()
        old, trail = self._c, self._trail
        if (
            old is None
            or self._ks is None
            or self._stale
            or trail.stale
            or self._updates >= self.refresh_every
            or c.generation != old.generation  # refactorised from scratch
            or trail.baseline != self._n
            or self.gp.num_data != trail.size
        ):
            self._recompute(c)
            return c
        n_kept, appended = trail.size - trail.num_new, trail.num_new
        if n_kept == self._n and not appended:
            self._c = c
            self.reused += 1
            return c
        if n_kept < self._n:
            if not self._exact_downdate(old, c):
                self._recompute(c)
                return c
            oldest = trail.removed_oldest()
            if oldest is not None:
                self._evict(old, oldest)
            else:
                self._remove(old, trail.removed(), trail.kept())
        if appended:
            self._extend(c)
        self._c = c
        self._clear_pending()
        self._updates += 1
        return c

    # ------------------------------------------------------------- queries
    def drop_queries(self, r: int) -> None:
        """Forget the first ``r`` queries (no computation)."""
        r = V.check_int(r, "r", minimum=0)
        if r > self._q:
            raise InputValidationError(f"r: {r} exceeds the {self._q} queries")
        self._q0 += r
        self._q -= r

    def remove_queries(self, rows: Sequence[int] | torch.Tensor) -> None:
        """Forget the queries at positions ``rows`` (``r`` distinct, in ``[0, q)``); the others
        keep their order and cached values (those after the first removed row move up).

        Raises:
            InputValidationError: naming ``rows``; nothing is changed then.
        """
        idx = as_indices(rows, "rows", n=self._q)
        if not idx:
            return
        keep = torch.ones(self._q, dtype=torch.bool)
        keep[list(idx)] = False
        i0, q0, q_new = idx[0], self._q0, self._q - len(idx)
        tail = (torch.arange(self._q)[keep][i0:] + q0).to(self._x.device)
        self._x[q0 + i0 : q0 + q_new] = self._x[tail]
        if self._ks is not None and self._var is not None:
            ns = self._ns()
            self._ks[:, q0 + i0 : q0 + q_new, ns] = self._ks[:, tail, ns]
            self._var[:, q0 + i0 : q0 + q_new] = self._var[:, tail]
        self._q = q_new

    def append_queries(self, x_new: torch.Tensor) -> None:
        """Add queries at the end (``r x d``); costs their own rows only (``O(k r n^2)``)."""
        xn, _ = self.gp.check_inputs(x_new, "x_new")
        xn = xn.detach()
        r = xn.shape[0]
        if r == 0:
            return
        with torch.no_grad():
            c = self._sync_factor()
            end = self._q0 + self._q
            if end + r > self._x.shape[0]:  # no room: compact to the front, with spare rows
                q_new = self._q + r
                qcap = int(1.25 * q_new) + 1
                x = self._x.new_empty(qcap, self._x.shape[1])
                x[: self._q] = self.x
                if self._ks is not None and self._fits(qcap, self._ks.shape[-1]):
                    k, ncap = self.gp.num_outputs, self._ks.shape[-1]
                    qs = self._qs()
                    ks = x.new_empty(k, qcap, ncap)
                    var = x.new_empty(k, qcap)
                    ks[:, : self._q] = self._ks[:, qs]
                    var[:, : self._q] = self._var[:, qs]  # type: ignore[index]
                    self._ks, self._var = ks, var
                else:
                    self._ks = self._var = None
                    self._c = None
                self._x, self._q0 = x, 0
                end = self._q
            self._x[end : end + r] = xn
            self._q += r
            if self._ks is None:
                return
            kb = c.cross_kernel(xn)
            self._ks[:, end : end + r, self._ns()] = kb
            self._var[:, end : end + r] = c.latent_variance(kb)  # type: ignore[index]

    def predict(self, *, include_noise: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance at the queries, as :meth:`GaussianProcess.predict`.

        Args:
            include_noise: add the likelihood noise to the variance.

        Returns:
            ``(mean, var)``, each ``q x k``.
        """
        with torch.no_grad():
            c = self._sync_factor()
            if self._ks is None:  # over the memory budget: plain blocked prediction
                mean, var = chunked(c.posterior, self.x)
            else:
                qs = self._qs()
                ks = self._ks[:, qs, self._ns()]
                mean = torch.matmul(ks, c.alpha.unsqueeze(-1)).squeeze(-1).transpose(0, 1)
                var = self._var[:, qs].clamp_min(0.0).transpose(0, 1)  # type: ignore[index]
            if include_noise:
                var = var + c.noise.view(1, -1)
        return mean, var
