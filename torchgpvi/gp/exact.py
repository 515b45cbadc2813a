"""The exact SE-ARD Gaussian process on GPyTorch, with cached factors and uncertain-input moments.

GPyTorch provides the model (:class:`gpytorch.models.ExactGP`), the kernel
(``ScaleKernel(RBFKernel(ard_num_dims=d))``, eq. 4), the likelihood and the exact marginal
log likelihood used by :meth:`GaussianProcess.fit`. What it lacks, and what this module adds:

* predictions at *uncertain* inputs (``expected_mean``, ``expected_moments``; eq. 7-8),
* a prediction cache keyed on the parameters' version counters, so it can never go stale
  (GPyTorch's own prediction strategy does when targets are edited or hyperparameters change
  in eval mode), with factors extended in ``O(n^2)`` when points are appended,
* batched predictions that cost one kernel matrix (the GPyTorch posterior call grows with the
  square of the number of queries).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gpytorch
import torch
from gpytorch.constraints import GreaterThan, Interval
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.likelihoods import GaussianLikelihood
from gpytorch.means import ZeroMean
from gpytorch.mlls import ExactMarginalLogLikelihood
from torch import nn

from torchgpvi import _validation as V
from torchgpvi import settings
from torchgpvi.errors import InputValidationError
from torchgpvi.gp import moments
from torchgpvi.gp.kernels import PeriodicImagesKernel
from torchgpvi.gp.linalg import cho_solve, cholesky_append, cholesky_with_jitter

__all__ = ["FixedQueries", "GaussianProcess", "Hyperparameters"]

# Each factorisation from scratch gets a new number; appends and target changes keep it, so a
# cache of query-side quantities knows when it can be extended instead of recomputed.
_GENERATION = itertools.count()


@dataclass(frozen=True)
class Hyperparameters:
    """A detached snapshot of a GP's hyperparameters (``k`` outputs, ``d`` inputs).

    Attributes:
        lengthscale: ``k x d`` lengthscales ``ell`` (``Lambda = diag(ell^2)``).
        outputscale: ``k`` signal variances ``sigma_f^2``.
        noise: ``k`` noise variances ``sigma_n^2``.
    """

    lengthscale: torch.Tensor
    outputscale: torch.Tensor
    noise: torch.Tensor


class _ExactGPModel(gpytorch.models.ExactGP):
    """``f ~ GP(0, sf2 * SE_ARD)`` with a batch of independent outputs."""

    def __init__(
        self,
        train_x: torch.Tensor,
        train_y: torch.Tensor,
        likelihood: GaussianLikelihood,
        covar_module: gpytorch.kernels.Kernel,
        batch_shape: torch.Size,
    ) -> None:
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = ZeroMean(batch_shape=batch_shape)
        self.covar_module = covar_module

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@dataclass
class _Cache:
    key: tuple
    L: torch.Tensor  # k x n x n, factor of K + sigma_n^2 I (+ jitter)
    alpha: torch.Tensor  # k x n
    X: torch.Tensor  # k x n x d, the support inputs (a batched view)
    ell: torch.Tensor  # k x d
    sf2: torch.Tensor  # k
    noise: torch.Tensor  # k
    kxx: torch.Tensor  # k, prior variance k(x, x)
    jitter: float
    generation: int = -1  # which factorisation from scratch this factor extends


def _chunked(fn, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Apply ``fn`` to row blocks of ``settings.query_chunk_size`` and concatenate.

    Many queries against many support points make ``q x n`` temporaries; in blocks they stay
    small enough for the allocator to reuse (one large temporary per operation is page-faulted in
    anew each time: measured 3x slower at 12,300 x 300).
    """
    size = settings.query_chunk_size.value()
    q = tensors[0].shape[0]
    if q <= size:
        return fn(*tensors)
    parts = [fn(*(t[i : i + size] for t in tensors)) for i in range(0, q, size)]
    return tuple(torch.cat(cols, dim=0) for cols in zip(*parts))


class GaussianProcess(nn.Module):
    """Exact GP regression with an SE-ARD kernel, ``k`` independent outputs, zero prior mean.

    With ``train_y`` of shape ``n x k`` the model is a batch of ``k`` GPs on the same inputs,
    one hyperparameter set each (GP^d: one GP per state coordinate).

    Args:
        train_x: ``n x d`` training inputs (``n`` may be 0).
        train_y: ``n`` (one output) or ``n x k`` targets.
        periodic: input coordinates that are angles; the kernel is made periodic in them by
            summing ``2 n_images + 1`` images (:class:`~torchgpvi.gp.kernels.PeriodicImagesKernel`)
            and their lengthscales are bounded by ``period / 4``.
        period: period of the periodic coordinates (``2 pi``).
        n_images: images on each side of the wrapped difference (``M``).
        noise_floor: lower bound of the noise variance (GPyTorch's default 1e-4 is too high for
            precise dynamics and too low for nothing; choose it for your sensor).
        lengthscale_bounds: ``(low, high)`` for all lengthscales (default ``(1e-4, 1e4)``).
        dtype: floating dtype; defaults to ``train_x``'s if floating, else float64.
        device: defaults to ``train_x``'s.

    Shapes in the methods use ``...`` for any batch of query points.
    """

    def __init__(
        self,
        train_x: torch.Tensor,
        train_y: torch.Tensor,
        *,
        periodic: Sequence[int] = (),
        period: float = 2 * math.pi,
        n_images: int = 1,
        noise_floor: float = 1e-6,
        lengthscale_bounds: tuple[float, float] | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self._config = {
            "periodic": tuple(periodic),
            "period": period,
            "n_images": n_images,
            "noise_floor": noise_floor,
            "lengthscale_bounds": lengthscale_bounds,
        }
        if dtype is None:
            dtype = (
                train_x.dtype
                if isinstance(train_x, torch.Tensor) and train_x.is_floating_point()
                else torch.float64
            )
        if device is None:
            device = train_x.device if isinstance(train_x, torch.Tensor) else torch.device("cpu")
        x = V.as_tensor(train_x, "train_x", dtype=dtype, device=device, ndim=2)
        y = V.as_tensor(train_y, "train_y", dtype=dtype, device=device, ndim=(1, 2))
        if y.shape[0] != x.shape[0]:
            raise InputValidationError(
                f"train_y: expected {x.shape[0]} rows to match train_x, got shape {tuple(y.shape)}"
            )
        self.single_output = y.ndim == 1
        Y = y.unsqueeze(-1) if self.single_output else y  # n x k
        self.input_dim = int(x.shape[1])
        self.num_outputs = int(Y.shape[1])
        if self.input_dim < 1 or self.num_outputs < 1:
            raise InputValidationError("train_x/train_y: need at least one input and one output")
        periodic = tuple(int(p) for p in periodic)
        for p in periodic:
            if not 0 <= p < self.input_dim:
                raise InputValidationError(
                    f"periodic: index {p} out of range for d={self.input_dim}"
                )
        self.periodic = periodic
        self.period = V.check_positive(period, "period")
        self.n_images = V.check_int(n_images, "n_images", minimum=0) if periodic else 0
        V.check_positive(noise_floor, "noise_floor")
        self.noise_floor = float(noise_floor)
        batch = torch.Size([self.num_outputs])
        lo, hi = (1e-4, 1e4) if lengthscale_bounds is None else lengthscale_bounds
        V.check_positive(lo, "lengthscale_bounds[0]")
        if not hi > lo:
            raise InputValidationError("lengthscale_bounds: need high > low")
        upper = torch.full((self.input_dim,), float(hi), dtype=torch.float64)
        for p in periodic:
            # Omitted images weigh < 2 exp(-((2M + 1) P / 2)^2 / (2 ell^2)) (wrapped
            # differences): at ell <= P / 4 and M = 1 that is 3e-8, so the kernel is periodic
            # and positive definite to that accuracy (jitter escalation covers the rest).
            upper[p] = min(float(hi), self.period / 4)
        if bool((upper <= lo).any()):
            raise InputValidationError("lengthscale_bounds: low must be below period / 4")
        ls_constraint = Interval(torch.full_like(upper, float(lo)), upper)
        rbf = RBFKernel(
            ard_num_dims=self.input_dim, batch_shape=batch, lengthscale_constraint=ls_constraint
        )
        base = (
            PeriodicImagesKernel(rbf, periodic, self.period, self.n_images, batch_shape=batch)
            if periodic
            else rbf
        )
        covar = ScaleKernel(base, batch_shape=batch)
        likelihood = GaussianLikelihood(
            batch_shape=batch, noise_constraint=GreaterThan(self.noise_floor)
        )
        self.model = _ExactGPModel(
            self._batched_x(x), Y.transpose(0, 1).contiguous(), likelihood, covar, batch
        )
        self.likelihood = likelihood
        self.to(dtype=dtype, device=device)
        self.model.eval()
        self.likelihood.eval()
        self._data_version = 0
        self._input_version = 0
        self._cache: _Cache | None = None
        self.initialize_from_data()

    # ------------------------------------------------------------------ data
    def _apply(self, fn, recurse=True):  # type: ignore[override]
        # ExactGP keeps its training data as plain attributes; move them with the module.
        super()._apply(fn, recurse)
        self.__dict__.pop("_param_tuple", None)
        model = self.model
        model.train_inputs = tuple(fn(t) for t in model.train_inputs)
        model.train_targets = fn(model.train_targets)
        self._input_version = getattr(self, "_input_version", 0) + 1
        self._cache = None
        return self

    def _batched_x(self, x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(0).expand(self.num_outputs, *x.shape)

    @property
    def train_x(self) -> torch.Tensor:
        """``n x d`` training inputs (a read-only view)."""
        return self.model.train_inputs[0][0]

    @property
    def train_y(self) -> torch.Tensor:
        """``n`` or ``n x k`` training targets (a copy's view; edit through ``set_train_data``)."""
        Y = self.model.train_targets.transpose(0, 1)
        return Y[:, 0] if self.single_output else Y

    @property
    def input_version(self) -> int:
        """Counter that changes whenever the training *inputs* change (not on new targets)."""
        return self._input_version

    @property
    def num_data(self) -> int:
        return int(self.model.train_targets.shape[-1])

    @property
    def dtype(self) -> torch.dtype:
        return self.model.train_targets.dtype

    @property
    def device(self) -> torch.device:
        return self.model.train_targets.device

    def _check_y(self, y: object, n: int, name: str) -> torch.Tensor:
        t = V.as_tensor(y, name, dtype=self.dtype, device=self.device, ndim=(1, 2))
        if self.single_output and t.ndim == 1:
            t = t.unsqueeze(-1)
        if t.ndim != 2 or t.shape != (n, self.num_outputs):
            want = (n,) if self.single_output else (n, self.num_outputs)
            raise InputValidationError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
        return t

    def set_train_data(self, train_x: torch.Tensor, train_y: torch.Tensor) -> None:
        """Replace the training data (any number of points) and drop the cache.

        Args:
            train_x: ``n x d``; train_y: ``n`` or ``n x k``.
        """
        x = V.as_tensor(
            train_x,
            "train_x",
            dtype=self.dtype,
            device=self.device,
            ndim=2,
            last_dim=self.input_dim,
        )
        Y = self._check_y(train_y, x.shape[0], "train_y")
        self._set_data(x, Y)
        self._input_version += 1
        self._cache = None

    def _set_data(self, x: torch.Tensor, Y: torch.Tensor) -> None:
        self.model.set_train_data(
            inputs=self._batched_x(x), targets=Y.transpose(0, 1).contiguous(), strict=False
        )
        self._data_version += 1

    def spawn(self, train_x: torch.Tensor, train_y: torch.Tensor) -> GaussianProcess:
        """A new GP with this one's configuration and hyperparameters on other data.

        Args:
            train_x: ``n x d``; train_y: ``n`` or ``n x k`` (same layout as this GP's).
        """
        other = GaussianProcess(
            train_x, train_y, dtype=self.dtype, device=self.device, **self._config
        )
        other.load_state_dict(self.state_dict())
        return other

    # ------------------------------------------------------- hyperparameters
    @property
    def kernel(self) -> ScaleKernel:
        return self.model.covar_module

    def _rbf(self) -> RBFKernel:
        base = self.kernel.base_kernel
        return base.base_kernel if isinstance(base, PeriodicImagesKernel) else base

    def hyperparameters(self) -> Hyperparameters:
        """Detached copies of the current hyperparameters (``k x d``, ``k``, ``k``)."""
        with torch.no_grad():
            return Hyperparameters(
                lengthscale=self._rbf().lengthscale.reshape(self.num_outputs, -1).clone(),
                outputscale=self.kernel.outputscale.reshape(self.num_outputs).clone(),
                noise=self.likelihood.noise.reshape(self.num_outputs).clone(),
            )

    def set_hyperparameters(
        self,
        lengthscale: object | None = None,
        outputscale: object | None = None,
        noise: object | None = None,
    ) -> None:
        """Set hyperparameters (broadcast to ``k x d``, ``k``, ``k``); ``None`` keeps a value."""
        k, d = self.num_outputs, self.input_dim
        kw = {"dtype": self.dtype, "device": self.device}
        vals = {}
        if lengthscale is not None:
            t = V.as_tensor(lengthscale, "lengthscale", **kw)
            if bool((t <= 0).any()):
                raise InputValidationError("lengthscale: must be > 0")
            vals["ls"] = torch.broadcast_to(t, (k, d)).reshape(k, 1, d)
        if outputscale is not None:
            t = V.as_tensor(outputscale, "outputscale", **kw)
            if bool((t <= 0).any()):
                raise InputValidationError("outputscale: must be > 0")
            vals["os"] = torch.broadcast_to(t, (k,))
        if noise is not None:
            t = V.as_tensor(noise, "noise", **kw)
            if bool((t < self.noise_floor).any()):
                raise InputValidationError(f"noise: must be >= noise_floor={self.noise_floor}")
            vals["nz"] = torch.broadcast_to(t, (k,)).reshape(k, 1)
        rbf = self._rbf()
        if "ls" in vals:
            lo = getattr(rbf.raw_lengthscale_constraint, "lower_bound", None)
            hi = getattr(rbf.raw_lengthscale_constraint, "upper_bound", None)
            ls = vals["ls"]
            if lo is not None and hi is not None and torch.isfinite(hi).all():
                span = hi - lo
                ls = ls.clamp(lo + 1e-6 * span, hi - 1e-6 * span)
            rbf.lengthscale = ls
        if "os" in vals:
            self.kernel.outputscale = vals["os"]
        if "nz" in vals:
            self.likelihood.noise = vals["nz"].clamp_min(self.noise_floor * (1 + 1e-9))
        # GPyTorch's setters write through ``.data``, which bypasses the version counters.
        self._cache = None

    def initialize_from_data(self) -> None:
        """Data-driven initial values: lengthscale = input std (1 if < 2 points; periodic
        coordinates capped at ``period / 4``), signal variance = target variance (1 if < 2
        points), noise = 1% of it (at least the floor). Guards tiny-data fits from collapse."""
        x, Y = self.train_x, self.model.train_targets.transpose(0, 1)
        n = x.shape[0]
        with torch.no_grad():
            if n >= 2:
                ls = x.std(dim=0).clamp_min(1e-2)
                sf2 = Y.var(dim=0).clamp_min(1e-6)
            else:
                ls = torch.ones(self.input_dim, dtype=self.dtype, device=self.device)
                sf2 = torch.ones(self.num_outputs, dtype=self.dtype, device=self.device)
            for p in self.periodic:
                ls[p] = min(float(ls[p]), self.period / 4)
            noise = (0.01 * sf2).clamp_min(self.noise_floor * 2)
        self.set_hyperparameters(lengthscale=ls, outputscale=sf2, noise=noise)

    def _hyper_tensors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Live (possibly grad-carrying) ``ell (k x d)``, ``sf2 (k)``, ``noise (k)``."""
        k = self.num_outputs
        return (
            self._rbf().lengthscale.reshape(k, self.input_dim),
            self.kernel.outputscale.reshape(k),
            self.likelihood.noise.reshape(k),
        )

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

    # ----------------------------------------------------------------- fit
    def mll(self) -> torch.Tensor:
        """Exact marginal log likelihood per data point, summed over outputs (a scalar tensor)."""
        if self.num_data == 0:
            raise InputValidationError("train_x: the GP has no data; the likelihood is undefined")
        mll = ExactMarginalLogLikelihood(self.likelihood, self.model)
        was_training = self.model.training
        self.model.train()  # the prior marginal of the data, not the posterior at them
        self.likelihood.train()
        try:
            with (
                gpytorch.settings.max_cholesky_size(10**6),
                gpytorch.settings.cholesky_max_tries(8),
            ):
                out = self.model(*self.model.train_inputs)
                return mll(out, self.model.train_targets).sum()
        finally:
            self.model.train(was_training)
            self.likelihood.train(was_training)

    def fit(
        self, steps: int = 100, lr: float = 0.05, *, should_stop: Callable[[], bool] | None = None
    ) -> list[float]:
        """Maximise the exact marginal likelihood with Adam.

        Uses :class:`gpytorch.mlls.ExactMarginalLogLikelihood` (per output, priors counted once
        per output) summed over the outputs.

        Args:
            steps: Adam steps.
            lr: learning rate.
            should_stop: checked before every step; returning True ends the fit early.

        Returns:
            The loss (negative MLL per data point, summed over outputs) before each step.
        """
        steps = V.check_int(steps, "steps", minimum=0)
        lr = V.check_positive(lr, "lr")
        if self.num_data == 0:
            raise InputValidationError("train_x: cannot fit a GP without data")
        params = list(self.parameters())
        flags = [p.requires_grad for p in params]
        for p in params:
            p.requires_grad_(True)
        self.model.train()
        self.likelihood.train()
        opt = torch.optim.Adam(params, lr=lr)
        losses = []
        try:
            with torch.enable_grad():
                for _ in range(steps):
                    if should_stop is not None and should_stop():
                        break
                    opt.zero_grad(set_to_none=True)
                    loss = -self.mll()
                    loss.backward()
                    opt.step()
                    losses.append(loss.detach())
        finally:
            self.model.eval()
            self.likelihood.eval()
            for p, f in zip(params, flags):
                p.requires_grad_(f)
        self._cache = None
        return torch.stack(losses).tolist() if losses else []

    # --------------------------------------------------------------- cache
    def _needs_graph(self) -> bool:
        return torch.is_grad_enabled() and any(p.requires_grad for p in self._params())

    def _per(self) -> dict[str, object]:
        """Keyword arguments of the moment functions describing the periodic coordinates."""
        return {"periodic": self.periodic, "period": self.period, "n_images": self.n_images}

    def _train_cov(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """GPyTorch's kernel matrix ``k x n1 x n2`` (no noise)."""
        return self.kernel(self._batched_x(x1), self._batched_x(x2)).to_dense()

    def _factorize(self) -> _Cache:
        ell, sf2, noise = self._hyper_tensors()
        x = self.train_x
        Y = self.model.train_targets  # k x n
        n = x.shape[0]
        k = self.num_outputs
        eye = torch.eye(n, dtype=self.dtype, device=self.device)
        if n > 0:
            Kxx = self._train_cov(x, x) + noise.view(k, 1, 1) * eye
            L, jitter = cholesky_with_jitter(Kxx)
            alpha = cho_solve(L, Y.unsqueeze(-1)).squeeze(-1)
        else:
            L = torch.zeros(k, 0, 0, dtype=self.dtype, device=self.device)
            alpha, jitter = Y, 0.0
        kxx = moments.periodic_kxx(ell, sf2, **self._per())
        return _Cache(
            self._param_key(),
            L,
            alpha,
            self._batched_x(x),
            ell,
            sf2,
            noise,
            kxx,
            jitter,
            next(_GENERATION),
        )

    def _state(self) -> _Cache:
        """The factors for the current data and hyperparameters (with graph if grads needed)."""
        if self._needs_graph():
            return self._factorize()
        key = self._param_key()
        if self._cache is None or self._cache.key != key:
            with torch.no_grad():
                self._cache = self._factorize()
        return self._cache

    def refresh(self) -> None:
        """Recompute the cached factors now (e.g. right after new hyperparameters arrive)."""
        self._cache = None
        with torch.no_grad():
            self._cache = self._factorize()

    @property
    def jitter(self) -> float:
        """The jitter the current factorisation needed (0.0 if none)."""
        return self._state().jitter

    # ----------------------------------------------- incremental (online) updates
    def append_data(self, x_new: torch.Tensor, y_new: torch.Tensor) -> None:
        """Append points; extends the cached factor in ``O(n^2 m)`` (no refactorisation).

        Args:
            x_new: ``m x d``; y_new: ``m`` or ``m x k``.
        """
        xn = V.as_tensor(
            x_new, "x_new", dtype=self.dtype, device=self.device, ndim=2, last_dim=self.input_dim
        )
        Yn = self._check_y(y_new, xn.shape[0], "y_new")
        valid = self._cache is not None and self._cache.key == self._param_key()
        x = torch.cat([self.train_x, xn], dim=0)
        Y = torch.cat([self.model.train_targets.transpose(0, 1), Yn], dim=0)
        self._input_version += 1
        if not valid:
            self._set_data(x, Y)
            self._cache = None
            return
        with torch.no_grad():
            c = self._cache
            k, m = self.num_outputs, xn.shape[0]
            B = self._train_cov(self.train_x, xn)
            C = self._train_cov(xn, xn) + c.noise.view(k, 1, 1) * torch.eye(
                m, dtype=self.dtype, device=self.device
            )
            L, jitter = cholesky_append(c.L, B, C)
            self._set_data(x, Y)
            self._cache = self._refit_alpha(c, L, max(c.jitter, jitter))

    def drop_first(self, r: int) -> None:
        """Remove the ``r`` oldest points; with a valid cache in ``O(n^3)`` matrix products.

        The factor of the remaining points is the Cholesky factor of ``L[r:] L[r:]^T`` (their
        block of ``K + sigma_n^2 I``, rebuilt from the cached factor), which avoids evaluating
        the kernel again; the targets are re-solved. Without a valid cache the data are just
        replaced.

        Args:
            r: number of points to drop from the front (``0 <= r <= n``).
        """
        n = self.num_data
        r = V.check_int(r, "r", minimum=0)
        if r > n:
            raise InputValidationError(f"r: {r} exceeds the {n} points")
        if r == 0:
            return
        c = self._cache
        valid = c is not None and c.key == self._param_key() and c.jitter == 0.0
        x = self.train_x[r:]
        Y = self.model.train_targets.transpose(0, 1)[r:]
        self._set_data(x, Y)
        self._input_version += 1
        if not valid or n - r == 0:
            self._cache = None
            return
        assert c is not None
        with torch.no_grad():
            Lr = c.L[:, r:, :]  # k x (n - r) x n
            A = torch.matmul(Lr, Lr.transpose(-1, -2))
            L, jitter = cholesky_with_jitter(0.5 * (A + A.transpose(-1, -2)))
            self._cache = _Cache(
                self._param_key(),
                L,
                cho_solve(L, self.model.train_targets.unsqueeze(-1)).squeeze(-1),
                self._batched_x(x),
                c.ell,
                c.sf2,
                c.noise,
                c.kxx,
                jitter,
                next(_GENERATION),
            )

    def set_targets(self, train_y: torch.Tensor) -> None:
        """Replace the targets only; re-solves ``alpha`` with the cached factor (``O(n^2)``).

        Args:
            train_y: ``n`` or ``n x k``.
        """
        Y = self._check_y(train_y, self.num_data, "train_y")
        valid = self._cache is not None and self._cache.key == self._param_key()
        self._set_data(self.train_x, Y)
        if not valid:
            self._cache = None
            return
        with torch.no_grad():
            self._cache = self._refit_alpha(self._cache, self._cache.L, self._cache.jitter)

    def _refit_alpha(self, c: _Cache, L: torch.Tensor, jitter: float) -> _Cache:
        Y = self.model.train_targets
        alpha = cho_solve(L, Y.unsqueeze(-1)).squeeze(-1) if Y.shape[-1] else Y
        return _Cache(
            self._param_key(),
            L,
            alpha,
            self._batched_x(self.train_x),
            c.ell,
            c.sf2,
            c.noise,
            c.kxx,
            jitter,
            c.generation,
        )

    # ---------------------------------------------------------- predictions
    def _queries(self, x: object, name: str) -> tuple[torch.Tensor, torch.Size]:
        t = (
            x
            if isinstance(x, torch.Tensor) and x.dtype == self.dtype
            else V.as_tensor(x, name, dtype=self.dtype, device=self.device, finite=False)
        )
        if t.ndim == 0 or t.shape[-1] != self.input_dim:
            raise InputValidationError(
                f"{name}: expected last dimension {self.input_dim}, got shape {tuple(t.shape)}"
            )
        if t.device != self.device:
            raise InputValidationError(f"{name}: on device {t.device}, the GP is on {self.device}")
        if settings.validate_inputs.value():
            V.check_finite(t, name)
        return t.reshape(-1, self.input_dim), t.shape[:-1]

    def _out(self, t: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """``q x k`` -> ``... x k`` or ``...``."""
        t = t.reshape(*batch, self.num_outputs)
        return t[..., 0] if self.single_output else t

    def _cross_reduced(self, xq: torch.Tensor, c: _Cache) -> torch.Tensor:
        """``k(xq, X)``: ``q x d`` -> ``k x q x n``."""
        return moments.se_cross_kernel(xq, c.X, c.ell, c.sf2, **self._per())

    def predict(
        self, x: torch.Tensor, *, include_noise: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance of the latent ``f`` at deterministic inputs (eq. 5-6).

        Args:
            x: ``... x d``.
            include_noise: add the likelihood noise ``sigma_n^2`` to the variance.

        Returns:
            ``(mean, var)``, each ``... x k`` (``...`` for one output).
        """
        xq, batch = self._queries(x, "x")
        c = self._state()
        mean, var = _chunked(lambda xs: self._predict_block(xs, c), xq)
        if include_noise:
            var = var + c.noise.view(1, -1)
        return self._out(mean, batch), self._out(var, batch)

    def _predict_block(self, xq: torch.Tensor, c: _Cache) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and latent variance, ``q x k`` each, for one block of queries ``q x d``."""
        q, n = xq.shape[0], self.num_data
        ks = self._cross_reduced(xq, c)  # k x q x n
        mean = torch.matmul(ks, c.alpha.unsqueeze(-1)).squeeze(-1).transpose(0, 1)
        if n:
            v = torch.linalg.solve_triangular(c.L, ks.transpose(-1, -2), upper=False)
            var = c.kxx.view(-1, 1) - v.square().sum(-2)  # k x q
        else:
            var = c.kxx.view(-1, 1).expand(-1, q)
        return mean, var.transpose(0, 1).clamp_min(0.0)

    def _uncertain(self, mu: object, var: object) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
        m, batch = self._queries(mu, "mu")
        vt = (
            var
            if isinstance(var, torch.Tensor) and var.dtype == self.dtype
            else V.as_tensor(var, "var", dtype=self.dtype, device=self.device, finite=False)
        )
        try:
            vt = torch.broadcast_to(vt, (*batch, self.input_dim)).reshape(-1, self.input_dim)
        except RuntimeError as exc:
            raise InputValidationError(
                f"var: shape {tuple(vt.shape)} does not broadcast to mu's "
                f"{(*batch, self.input_dim)}"
            ) from exc
        if settings.validate_inputs.value():
            V.check_finite(vt, "var")
            if bool((vt < 0).any()):
                raise InputValidationError("var: variances must be >= 0")
        return m, vt, batch

    def expected_mean(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``E_{x ~ N(mu, diag var)}[m(x)]``, the moment-matched posterior mean (eq. 8).

        Exact for the SE kernel: the kernel with ``Lambda' = Lambda + Sigma`` and
        ``sf2' = |Lambda^-1 Sigma + I|^-1/2 sf2``, weighted by the cached
        ``alpha = (K + sigma_n^2 I)^-1 y``. Differentiable w.r.t. ``mu``, ``var`` and (when the
        hyperparameters require grad and grad mode is on) the hyperparameters.

        Args:
            mu: ``... x d`` input means.
            var: ``... x d`` diagonal input variances (>= 0; broadcasts against ``mu``).

        Returns:
            ``... x k`` (``...`` for one output).
        """
        m, vt, batch = self._uncertain(mu, var)
        c = self._state()
        per = self._per()
        if moments._fast_path(m):  # blocks its own temporaries
            out = moments.expected_mean(m, vt, c.X, c.alpha, c.ell, c.sf2, **per)
            return self._out(out, batch)
        (out,) = _chunked(
            lambda ms, vs: (moments.expected_mean(ms, vs, c.X, c.alpha, c.ell, c.sf2, **per),),
            m,
            vt,
        )
        return self._out(out, batch)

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
            ``(mean, var)``, each ``... x k`` (``...`` for one output).
        """
        m, vt, batch = self._uncertain(mu, var)
        c = self._state()
        n = self.num_data
        if n == 0:
            zeros = torch.zeros(m.shape[0], self.num_outputs, dtype=self.dtype, device=self.device)
            return self._out(zeros, batch), self._out(zeros + c.kxx.view(1, -1), batch)
        kinv = torch.cholesky_inverse(c.L)
        mean, v = moments.expected_moments(
            m, vt, c.X, c.alpha, c.ell, c.sf2, kinv, c.kxx, **self._per()
        )
        return self._out(mean, batch), self._out(v, batch)

    def extra_repr(self) -> str:
        return (
            f"input_dim={self.input_dim}, num_outputs={self.num_outputs}, n={self.num_data}, "
            f"periodic={self.periodic}"
        )


class FixedQueries:
    """Repeated predictions of one GP at one (slowly changing) set of query points.

    A value sweep asks the dynamics GP, at every step, for the same ``q`` inputs (every support
    state with every action) while the GP changes a little: new targets (eq. 9 projections),
    an appended point, the oldest point evicted. This keeps the cross-covariance ``k(x, X)``
    (``k x q x n``) and the latent variance (``k x q``) for the GP's current support set and
    updates them instead of recomputing. A call costs

    * one matrix product, ``O(k q n)``, when only the targets changed;
    * ``O(k q n m + k n^2 m)`` when ``m`` support points were appended: with
      ``L_new = [[L, 0], [L_21, L_22]]``, ``G = L^-T L_21^T = K^-1 B`` and
      ``R = k(x, X_new) - k(x, X) G``, the variance drops by the column sums of
      ``(L_22^-1 R^T)^2``;
    * ``O(k q n r + k n^2 r)`` when the ``r`` oldest points were dropped (same hyperparameters):
      with the *old* ``K``, ``W = K^-1 E_r`` and ``Z = k(x, X) W``, the variance grows by
      ``diag(Z W_rr^-1 Z^T)`` (the posterior without those points);
    * a recomputation, ``O(k q n^2)``, after anything else (new hyperparameters, a factor that
      needed jitter, or every ``refresh_every`` updates, against drift).

    Queries can be appended (:meth:`append_queries`, ``O(k r n^2)`` for ``r`` new ones) and
    dropped from the front (:meth:`drop_queries`, free). Results equal
    :meth:`GaussianProcess.predict` at the same inputs (to round-off). The cache uses at most
    ``settings.fixed_query_cache_mb`` megabytes; above that every call recomputes in blocks, as
    ``predict`` does. No gradients flow through it (use ``predict`` for those).

    Args:
        gp: the GP.
        x: ``q x d`` query inputs (copied).
        refresh_every: incremental updates after which everything is recomputed.
    """

    def __init__(self, gp: GaussianProcess, x: torch.Tensor, refresh_every: int = 500) -> None:
        xq, _ = gp._queries(x, "x")
        self.gp = gp
        self.refresh_every = V.check_int(refresh_every, "refresh_every", minimum=1)
        self._x = xq.detach().clone()  # qcap x d buffer; queries are rows [q0, q0 + q)
        self._q0, self._q = 0, xq.shape[0]
        self._c: _Cache | None = None  # the GP factor the cache matches
        self._X: torch.Tensor | None = None  # n x d, the support inputs it matches
        self._s0 = 0  # support columns are [s0, s0 + n) of the buffer
        self._ks: torch.Tensor | None = None  # k x qcap x ncap
        self._var: torch.Tensor | None = None  # k x qcap
        self._updates = 0
        self.recomputed = 0  # counters, for tests and benchmarks
        self.extended = 0
        self.evicted = 0
        self.reused = 0

    @property
    def x(self) -> torch.Tensor:
        """``q x d`` the current queries (a view)."""
        return self._x[self._q0 : self._q0 + self._q]

    @property
    def num_queries(self) -> int:
        return self._q

    def _fits(self, q: int, n: int) -> bool:
        nbytes = self.gp.num_outputs * q * (n + 1) * self._x.element_size()
        return nbytes <= settings.fixed_query_cache_mb.value() * 2**20

    @property
    def _n(self) -> int:
        return 0 if self._X is None else self._X.shape[0]

    def _qs(self) -> slice:
        return slice(self._q0, self._q0 + self._q)

    def _ns(self) -> slice:
        return slice(self._s0, self._s0 + self._n)

    def _var_block(self, ks: torch.Tensor, c: _Cache) -> torch.Tensor:
        """Latent variance ``k x r`` of queries with cross-covariance ``ks`` (``k x r x n``)."""
        var = c.kxx.view(-1, 1).expand(ks.shape[0], ks.shape[1]).clone()
        if ks.shape[-1]:
            v = torch.linalg.solve_triangular(c.L, ks.transpose(-1, -2), upper=False)
            var -= v.square().sum(-2)
        return var

    def _recompute(self, c: _Cache) -> None:
        gp, n = self.gp, self.gp.num_data
        k, q = gp.num_outputs, self._q
        self._ks = self._var = None
        self._c, self._X = c, gp.train_x.clone()
        self._x, self._q0, self._s0, self._updates = self.x.clone(), 0, 0, 0
        if not self._fits(q, n):
            return
        ks = self._x.new_empty(k, q, max(8, int(1.25 * n)))
        var = self._x.new_empty(k, q)
        size = settings.query_chunk_size.value()
        for i in range(0, q, size):
            j = min(q, i + size)
            kb = gp._cross_reduced(self._x[i:j], c)  # k x b x n
            ks[:, i:j, :n] = kb
            var[:, i:j] = self._var_block(kb, c)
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

    def _evict(self, c_old: _Cache, r: int) -> None:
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
        self._X = self._X[r:]  # type: ignore[index]
        self.evicted += 1

    def _extend(self, c: _Cache) -> None:
        """Append the GP's support points after the cached ones (``c``: the new factor)."""
        assert self._ks is not None and self._var is not None and self._X is not None
        gp, n0, n = self.gp, self._n, self.gp.num_data
        m = n - n0
        self._room(m)
        qs = self._qs()
        X_new = c.X[:, n0:n]  # k x m x d
        k_new = moments.se_cross_kernel(self.x, X_new, c.ell, c.sf2, **gp._per())  # k x q x m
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
        self._X = torch.cat([self._X, gp.train_x[n0:n]])
        self.extended += 1

    def _same_hypers(self, a: _Cache, b: _Cache) -> bool:
        return (
            a.jitter == 0.0
            and b.jitter == 0.0
            and torch.equal(a.ell, b.ell)
            and torch.equal(a.sf2, b.sf2)
            and torch.equal(a.noise, b.noise)
        )

    def _sync_factor(self) -> _Cache:
        c = self.gp._state()
        old = self._c
        if old is None or self._ks is None or self._updates >= self.refresh_every:
            self._recompute(c)
            return c
        if c is old or (c.generation == old.generation and self.gp.num_data == self._n):
            self._c = c
            self.reused += 1
            return c
        X, n0, n = self.gp.train_x, self._n, self.gp.num_data
        assert self._X is not None
        if c.generation != old.generation:
            # an eviction of the oldest points (perhaps followed by appends), same hypers?
            r = next(
                (
                    r
                    for r in range(1, min(n0, 8) + 1)
                    if n >= n0 - r and torch.equal(X[: n0 - r], self._X[r:])
                ),
                0,
            )
            if not r or not self._same_hypers(old, c):
                self._recompute(c)
                return c
            self._evict(old, r)
        elif n < n0:
            self._recompute(c)
            return c
        if self.gp.num_data > self._n:
            self._extend(c)
        self._c = c
        self._updates += 1
        return c

    def drop_queries(self, r: int) -> None:
        """Forget the first ``r`` queries (no computation)."""
        r = V.check_int(r, "r", minimum=0)
        if r > self._q:
            raise InputValidationError(f"r: {r} exceeds the {self._q} queries")
        self._q0 += r
        self._q -= r

    def append_queries(self, x_new: torch.Tensor) -> None:
        """Add queries at the end (``r x d``); costs their own rows only (``O(k r n^2)``)."""
        xn, _ = self.gp._queries(x_new, "x_new")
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
            kb = self.gp._cross_reduced(xn, c)
            self._ks[:, end : end + r, self._ns()] = kb
            self._var[:, end : end + r] = self._var_block(kb, c)  # type: ignore[index]

    def predict(self, *, include_noise: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance at the queries, as :meth:`GaussianProcess.predict`.

        Args:
            include_noise: add the likelihood noise to the variance.

        Returns:
            ``(mean, var)``, each ``q x k`` (``q`` for one output).
        """
        gp = self.gp
        with torch.no_grad():
            c = self._sync_factor()
            if self._ks is None:  # over the memory budget: plain blocked prediction
                mean, var = _chunked(lambda xs: gp._predict_block(xs, c), self.x)
            else:
                qs = self._qs()
                ks = self._ks[:, qs, self._ns()]
                mean = torch.matmul(ks, c.alpha.unsqueeze(-1)).squeeze(-1).transpose(0, 1)
                var = self._var[:, qs].clamp_min(0.0).transpose(0, 1)  # type: ignore[index]
            if include_noise:
                var = var + c.noise.view(1, -1)
        if gp.single_output:
            return mean[:, 0], var[:, 0]
        return mean, var
