"""The exact SE-ARD GP: data, a cached factorisation, predictions at certain and uncertain inputs.

:class:`GaussianProcess` adds to GPyTorch's exact GP (:class:`~torchgpvi.gp.model.SEKernelGP`:
kernel, likelihood, hyperparameters, fit) what the value iteration needs:

* predictions at *uncertain* inputs (``expected_mean``, ``expected_moments``; eq. 7-8) and the
  expected kernel matrix itself (``expected_kernel``),
* a :class:`~torchgpvi.gp.factor.Factor` cached on the parameters' version counters, so it can
  never go stale (GPyTorch's own prediction strategy does when targets are edited or
  hyperparameters change in eval mode), updated without new kernel evaluations when points are
  appended, the oldest or any others removed, or the targets replaced,
* change events (:mod:`~torchgpvi.gp.events`) for the caches built on it,
* batched predictions that cost one kernel matrix (the GPyTorch posterior call grows with the
  square of the number of queries).

Predictions always keep the output dimension: ``... x d`` queries give ``... x k`` results.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, replace

import torch

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError
from torchgpvi.gp import moments
from torchgpvi.gp.events import ChangeSource
from torchgpvi.gp.factor import Factor
from torchgpvi.gp.inputs import as_indices, as_queries, as_targets, as_uncertain
from torchgpvi.gp.linalg import chunked
from torchgpvi.gp.model import GPConfig, Hyperparameters, SEKernelGP

__all__ = ["GaussianProcess", "GPConfig", "Hyperparameters"]


class GaussianProcess(SEKernelGP, ChangeSource):
    """Exact GP regression with an SE-ARD kernel, ``k`` independent outputs, zero prior mean.

    With ``targets`` of shape ``n x k`` the model is a batch of ``k`` GPs on the same inputs,
    one hyperparameter set each (GP^d: one GP per state coordinate).

    Args:
        inputs: ``n x d`` training inputs (``n`` may be 0).
        targets: ``n x k`` training targets (an ``n`` vector means ``k = 1``).
        periodic: input coordinates that are angles; the kernel is made periodic in them by
            summing ``2 n_images + 1`` images (:class:`~torchgpvi.gp.kernels.PeriodicImagesKernel`)
            and their lengthscales are bounded by ``period / 4``.
        period: period of the periodic coordinates (``2 pi``).
        n_images: images on each side of the wrapped difference (``M``).
        noise_floor: lower bound of the noise variance (GPyTorch's default 1e-4 is too high for
            precise dynamics; choose it for your sensor).
        lengthscale_bounds: ``(low, high)`` for all lengthscales (default ``(1e-4, 1e4)``).
        dtype: floating dtype; defaults to ``inputs``' if floating, else float64.
        device: defaults to ``inputs``'.

    Shapes in the methods use ``...`` for any batch of query points.
    """

    def __init__(
        self,
        inputs: torch.Tensor,
        targets: torch.Tensor,
        *,
        periodic: Sequence[int] = (),
        period: float = 2 * math.pi,
        n_images: int = 1,
        noise_floor: float = 1e-6,
        lengthscale_bounds: tuple[float, float] | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if dtype is None:
            dtype = (
                inputs.dtype
                if isinstance(inputs, torch.Tensor) and inputs.is_floating_point()
                else torch.float64
            )
        if device is None:
            device = inputs.device if isinstance(inputs, torch.Tensor) else torch.device("cpu")
        x = V.as_tensor(inputs, "inputs", dtype=dtype, device=device, ndim=2)
        y = V.as_tensor(targets, "targets", dtype=dtype, device=device, ndim=(1, 2))
        if y.shape[0] != x.shape[0]:
            raise InputValidationError(
                f"targets: expected {x.shape[0]} rows to match inputs, got shape {tuple(y.shape)}"
            )
        config = GPConfig(tuple(periodic), period, n_images, noise_floor, lengthscale_bounds)
        super().__init__(x, y.unsqueeze(-1) if y.ndim == 1 else y, config, dtype, device)
        self._data_version = 0
        self._input_version = 0
        self._cache: Factor | None = None
        self.register_load_state_dict_post_hook(GaussianProcess._after_load)
        self.initialize_from_data()

    @classmethod
    def from_config(
        cls,
        inputs: torch.Tensor,
        targets: torch.Tensor,
        config: GPConfig,
        *,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> GaussianProcess:
        """A GP with the configuration ``config`` (data-driven initial hyperparameters).

        Args:
            inputs: ``n x d``; targets: ``n x k``; config: e.g. another GP's :attr:`config`.
        """
        return cls(inputs, targets, **asdict(config), dtype=dtype, device=device)

    def spawn(self, inputs: torch.Tensor, targets: torch.Tensor) -> GaussianProcess:
        """A new GP with this one's configuration and hyperparameters on other data.

        Args:
            inputs: ``n x d``; targets: ``n x k``.
        """
        other = GaussianProcess.from_config(
            inputs, targets, self.config, dtype=self.dtype, device=self.device
        )
        other.load_state_dict(self.state_dict())
        return other

    # ---------------------------------------------------------------- events
    def _hyperparameters_changed(self) -> None:
        self._cache = None
        self._emit("hyperparameters")

    @staticmethod
    def _after_load(self: GaussianProcess, incompatible: object) -> None:
        # load_state_dict bumps the parameters' version counters (the cache key sees it); a
        # static hook (the module is its first argument) holds no reference to the module
        self._emit("hyperparameters")

    def _data_moved(self) -> None:
        self._input_version = getattr(self, "_input_version", 0) + 1
        self._cache = None
        self._emit("reset")

    # ------------------------------------------------------------------ data
    @property
    def input_version(self) -> int:
        """Counter that changes whenever the training *inputs* change (not on new targets)."""
        return self._input_version

    def _check_targets(self, y: object, n: int, name: str) -> torch.Tensor:
        kw = {"dtype": self.dtype, "device": self.device}
        return as_targets(y, name, n=n, num_outputs=self.num_outputs, **kw)

    def _check_new_inputs(self, x: object, name: str) -> torch.Tensor:
        return V.as_tensor(
            x, name, dtype=self.dtype, device=self.device, ndim=2, last_dim=self.input_dim
        )

    def set_train_data(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Replace the training data (any number of points); the factor is recomputed.

        Args:
            inputs: ``n x d``; targets: ``n x k``.
        """
        x = self._check_new_inputs(inputs, "inputs")
        Y = self._check_targets(targets, x.shape[0], "targets")
        self._set_data(x, Y)
        self._input_version += 1
        self._cache = None
        self._emit("reset")

    def _set_data(self, x: torch.Tensor, Y: torch.Tensor) -> None:
        self.model.set_train_data(
            inputs=self._batched(x), targets=Y.transpose(0, 1).contiguous(), strict=False
        )
        self._data_version += 1

    def _valid_cache(self) -> Factor | None:
        c = self._cache
        return c if c is not None and c.key == self._param_key() else None

    def append_data(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Append ``m`` points; extends the cached factor in ``O(n^2 m)`` (no refactorisation).

        Args:
            inputs: ``m x d``; targets: ``m x k``.
        """
        xn = self._check_new_inputs(inputs, "inputs")
        Yn = self._check_targets(targets, xn.shape[0], "targets")
        c = self._valid_cache()
        x = torch.cat([self.inputs, xn], dim=0)
        Y = torch.cat([self.targets, Yn], dim=0)
        self._input_version += 1
        if c is None:
            self._set_data(x, Y)
            self._cache = None
        else:
            with torch.no_grad():
                B = self._train_cov(self.inputs, xn)
                C = self._train_cov(xn, xn)
                self._set_data(x, Y)
                self._cache = c.appended(
                    B, C, self._batched(self.inputs), self.model.train_targets, self._param_key()
                )
        self._emit("append", int(xn.shape[0]))

    def drop_first(self, r: int) -> None:
        """Remove the ``r`` oldest points; with a valid factor from it alone (``O(n^3)`` products).

        See :meth:`Factor.dropped_first`; without a valid factor the data are just replaced.

        Args:
            r: number of points to drop from the front (``0 <= r <= n``).
        """
        n = self.num_data
        r = V.check_int(r, "r", minimum=0)
        if r > n:
            raise InputValidationError(f"r: {r} exceeds the {n} points")
        if r == 0:
            return
        c = self._valid_cache()
        if c is not None and c.jitter != 0.0:
            c = None
        x = self.inputs[r:]
        self._set_data(x, self.targets[r:])
        self._input_version += 1
        if c is None or n - r == 0:
            self._cache = None
        else:
            with torch.no_grad():
                self._cache = c.dropped_first(
                    r, self._batched(x), self.model.train_targets, self._param_key()
                )
        self._emit("evict", r)

    def remove_data(self, indices: Sequence[int] | torch.Tensor) -> None:
        """Remove the points at ``indices``; the rest keep their order. With a valid factor the
        new one comes from it alone (:meth:`Factor.removed`; no kernel evaluation).

        Announced as ``Change("remove", r, indices)`` (sorted); nothing is said for no indices.

        Args:
            indices: ``r`` distinct positions in ``[0, n)`` (ints or a 1-D integer tensor).

        Raises:
            InputValidationError: naming ``indices``; nothing is changed then.
        """
        n = self.num_data
        idx = as_indices(indices, "indices", n=n)
        if not idx:
            return
        c = self._valid_cache()
        if c is not None and c.jitter != 0.0:
            c = None
        mask = torch.ones(n, dtype=torch.bool)
        mask[list(idx)] = False
        keep = torch.arange(n)[mask].to(self.device)
        x = self.inputs[keep]
        self._set_data(x, self.targets[keep])
        self._input_version += 1
        if c is None or n == len(idx):
            self._cache = None
        else:
            with torch.no_grad():
                self._cache = c.removed(
                    keep, idx[0], self._batched(x), self.model.train_targets, self._param_key()
                )
        self._emit("remove", len(idx), idx)

    def set_targets(self, targets: torch.Tensor) -> None:
        """Replace the targets only; re-solves ``alpha`` with the cached factor (``O(n^2)``).

        Args:
            targets: ``n x k``.
        """
        Y = self._check_targets(targets, self.num_data, "targets")
        c = self._valid_cache()
        self._set_data(self.inputs, Y)
        if c is None:
            self._cache = None
        else:
            with torch.no_grad():
                self._cache = c.retargeted(
                    self._batched(self.inputs), self.model.train_targets, self._param_key()
                )
        self._emit("targets")

    # ------------------------------------------------------------ the factor
    def _params(self) -> tuple[torch.nn.Parameter, ...]:
        ps = self.__dict__.get("_param_tuple")
        if ps is None:
            ps = tuple(self.parameters())
            self.__dict__["_param_tuple"] = ps
        return ps

    def _param_key(self) -> tuple:
        # In-place updates (optimizer steps, ``load_state_dict``) bump ``_version``; writes
        # through ``.data`` do not: after those call :meth:`refresh`.
        ps = self._params()
        return (self._data_version, *(p._version for p in ps), *(id(p) for p in ps))

    def _needs_graph(self) -> bool:
        return torch.is_grad_enabled() and any(p.requires_grad for p in self._params())

    def _train_cov(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """GPyTorch's kernel matrix ``k x n1 x n2`` (no noise)."""
        return self.kernel(self._batched(x1), self._batched(x2)).to_dense()

    def _factorize(self) -> Factor:
        ell, sf2, noise = self._hyper_tensors()
        x = self.inputs
        n, k = x.shape[0], self.num_outputs
        K = None
        if n > 0:
            eye = torch.eye(n, dtype=self.dtype, device=self.device)
            K = self._train_cov(x, x) + noise.view(k, 1, 1) * eye
        return Factor.factorize(
            K,
            self.model.train_targets,
            self._batched(x),
            ell,
            sf2,
            noise,
            periodic=self.periodic,
            period=self.period,
            n_images=self.n_images,
            key=self._param_key(),
        )

    def factor(self) -> Factor:
        """The factorisation for the current data and hyperparameters.

        Cached (and detached) unless the hyperparameters require grad in grad mode; then a new
        one with the autograd graph.
        """
        if self._needs_graph():
            return self._factorize()
        if self._valid_cache() is None:
            with torch.no_grad():
                self._cache = self._factorize()
        return self._cache  # type: ignore[return-value]

    def adopt(self, inputs: torch.Tensor, targets: torch.Tensor, factor: Factor) -> None:
        """Take over data and their factorisation computed elsewhere (another process's copy
        of this GP with the same hyperparameters), without factorising again.

        Args:
            inputs: ``n x d``; targets: ``n x k``.
            factor: a :class:`Factor` of exactly these data under this GP's current
                hyperparameters (e.g. another copy's :meth:`factor` after ``load_state_dict`` of
                its state); its tensors are moved to this GP's device and dtype.

        Raises:
            InputValidationError: if the factor's size does not match the data.
        """
        x = self._check_new_inputs(inputs, "inputs")
        Y = self._check_targets(targets, x.shape[0], "targets")
        if factor.num_data != x.shape[0] or factor.num_outputs != self.num_outputs:
            raise InputValidationError(
                f"factor: of {factor.num_outputs} x {factor.num_data} points, the data have "
                f"{self.num_outputs} x {x.shape[0]}"
            )
        self._set_data(x, Y)
        self._input_version += 1
        kw = {"dtype": self.dtype, "device": self.device}
        self._cache = replace(
            factor,
            L=factor.L.to(**kw),
            alpha=factor.alpha.to(**kw),
            X=self._batched(x),
            lengthscale=factor.lengthscale.to(**kw),
            outputscale=factor.outputscale.to(**kw),
            noise=factor.noise.to(**kw),
            prior_var=factor.prior_var.to(**kw),
            key=self._param_key(),
        )
        self._emit("reset")

    def refresh(self) -> None:
        """Recompute the factor now (e.g. after writing parameters through ``.data``)."""
        self._cache = None
        with torch.no_grad():
            self._cache = self._factorize()

    @property
    def jitter(self) -> float:
        """The jitter the current factorisation needed (0.0 if none)."""
        return self.factor().jitter

    def solve(self, rhs: torch.Tensor) -> torch.Tensor:
        """``(K + sigma_n^2 I)^-1 rhs`` per output with the factor: ``k x n x r`` (or ``n x r``,
        applied for every output) -> ``k x n x r``."""
        return self.factor().solve(rhs)

    # ---------------------------------------------------------- predictions
    def check_inputs(self, x: object, name: str = "x") -> tuple[torch.Tensor, torch.Size]:
        """Validate query inputs ``... x d``: returns them as ``q x d`` and the batch shape."""
        return as_queries(x, name, input_dim=self.input_dim, dtype=self.dtype, device=self.device)

    def _out(self, t: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """``q x k`` -> ``... x k``."""
        return t.reshape(*batch, self.num_outputs)

    def predict(
        self, x: torch.Tensor, *, include_noise: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance of the latent ``f`` at deterministic inputs (eq. 5-6).

        Args:
            x: ``... x d``.
            include_noise: add the likelihood noise ``sigma_n^2`` to the variance.

        Returns:
            ``(mean, var)``, each ``... x k``.
        """
        xq, batch = self.check_inputs(x, "x")
        c = self.factor()
        mean, var = chunked(c.posterior, xq)
        if include_noise:
            var = var + c.noise.view(1, -1)
        return self._out(mean, batch), self._out(var, batch)

    def _uncertain(self, mu: object, var: object) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
        kw = {"input_dim": self.input_dim, "dtype": self.dtype, "device": self.device}
        return as_uncertain(mu, var, **kw)

    def expected_mean(
        self,
        mu: torch.Tensor,
        var: torch.Tensor,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """``E_{x ~ N(mu, diag var)}[m(x)]``, the moment-matched posterior mean (eq. 8).

        Exact for the SE kernel: the kernel with ``Lambda' = Lambda + Sigma`` and
        ``sf2' = |Lambda^-1 Sigma + I|^-1/2 sf2``, weighted by the cached
        ``alpha = (K + sigma_n^2 I)^-1 y``. Differentiable w.r.t. ``mu``, ``var`` and (when the
        hyperparameters require grad and grad mode is on) the hyperparameters.

        Args:
            mu: ``... x d`` input means.
            var: ``... x d`` diagonal input variances (>= 0; broadcasts against ``mu``).
            n_images: periodic images per side to sum (default: the kernel's own ``M``; fewer
                truncate the sum, see :meth:`~torchgpvi.gp.factor.Factor.images_needed` for
                the number a tolerance allows).
            cutoff: drop the eq. 8 terms below this bound (see
                :func:`~torchgpvi.gp.moments.sum_exp_products_cutoff`: each result moves by at
                most ``cutoff x sf2 x K x ||alpha||_1``, ``K`` periodic images per point); on
                the CPU without autograd in float64 only (``0``: every term).

        Returns:
            ``... x k``.
        """
        if n_images is not None:
            n_images = V.check_int(n_images, "n_images", minimum=0)
        if not 0.0 <= cutoff < 1.0:
            raise InputValidationError(f"cutoff: expected a bound in [0, 1), got {cutoff!r}")
        m, vt, batch = self._uncertain(mu, var)
        out = self.factor().expected_mean(m, vt, n_images=n_images, cutoff=cutoff)
        return self._out(out, batch)

    def expected_kernel(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``W = E_{x ~ N(mu, diag var)}[k(x, X)]`` against the support inputs ``X`` (eq. 8).

        With :meth:`solve`, ``W (K + sigma_n^2 I)^-1`` is the linear map from targets to
        :meth:`expected_mean` (e.g. for the spectral radius of a Bellman backup).

        Args:
            mu: ``... x d``; var: ``... x d`` (broadcasts against ``mu``).

        Returns:
            ``k x ... x n``.
        """
        m, vt, batch = self._uncertain(mu, var)
        W = self.factor().expected_kernel(m, vt)  # k x q x n
        return W.reshape(self.num_outputs, *batch, W.shape[-1])

    def expected_moments(
        self, mu: torch.Tensor, var: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact mean and variance of the prediction of ``f(x)`` for ``x ~ N(mu, diag var)``.

        The variance is that of the predictive distribution of ``f(x)`` (latent, no noise),
        ``Var[m(x)] + E[v(x)]``, per output. Memory is ``O(q n^2)``: meant for multi-step
        prediction of a few states, not for sweeps.

        Args:
            mu: ``... x d``; var: ``... x d``.

        Returns:
            ``(mean, var)``, each ``... x k``.
        """
        m, vt, batch = self._uncertain(mu, var)
        c = self.factor()
        if self.num_data == 0:
            zeros = torch.zeros(m.shape[0], self.num_outputs, dtype=self.dtype, device=self.device)
            return self._out(zeros, batch), self._out(zeros + c.prior_var.view(1, -1), batch)
        kinv = torch.cholesky_inverse(c.L)
        mean, v = moments.expected_moments(
            m,
            vt,
            c.X,
            c.alpha,
            c.lengthscale,
            c.outputscale,
            kinv,
            c.prior_var,
            **c.kernel_kwargs,
        )
        return self._out(mean, batch), self._out(v, batch)

    def extra_repr(self) -> str:
        return (
            f"input_dim={self.input_dim}, num_outputs={self.num_outputs}, n={self.num_data}, "
            f"periodic={self.periodic}"
        )
