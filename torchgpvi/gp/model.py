"""The prior of the exact GP on GPyTorch: SE-ARD kernel, likelihood, hyperparameters, fit.

GPyTorch provides the model (:class:`gpytorch.models.ExactGP`), the kernel
(``ScaleKernel(RBFKernel(ard_num_dims=d))``, eq. 4, made periodic in angle coordinates by
:class:`~torchgpvi.gp.kernels.PeriodicImagesKernel`), the Gaussian likelihood and the exact
marginal log likelihood. :class:`SEKernelGP` builds them from a :class:`GPConfig`, reads and
writes the hyperparameters (:class:`Hyperparameters`), and fits them by Adam (or L-BFGS). The
posterior, its cached factorisation and the online updates are
:class:`~torchgpvi.gp.GaussianProcess`'s, which derives from it.

Shapes: ``n`` points, ``d`` inputs, ``k`` outputs (a batch of ``k`` independent GPs on the same
inputs, one hyperparameter set each).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterator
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
from torchgpvi.errors import InputValidationError
from torchgpvi.gp.kernels import PeriodicImagesKernel

__all__ = ["GPConfig", "Hyperparameters", "SEKernelGP"]


@dataclass(frozen=True)
class GPConfig:
    """What a GP is, apart from its data and hyperparameters (its constructor's keywords).

    Attributes:
        periodic: input coordinates that are angles (periodic kernel, lengthscale <= period / 4).
        period: their period.
        n_images: images on each side of the wrapped difference (``M``).
        noise_floor: lower bound of the noise variance.
        lengthscale_bounds: ``(low, high)`` for all lengthscales (``None``: ``(1e-4, 1e4)``);
            ``high`` may also be one bound per input coordinate.
    """

    periodic: tuple[int, ...] = ()
    period: float = 2 * math.pi
    n_images: int = 1
    noise_floor: float = 1e-6
    lengthscale_bounds: tuple[float, float | tuple[float, ...]] | None = None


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


class SEKernelGP(nn.Module):
    """GPyTorch's exact GP with an SE-ARD kernel and ``k`` independent outputs: the prior part.

    Args:
        inputs: ``n x d`` validated training inputs (``n`` may be 0).
        targets: ``n x k`` validated training targets.
        config: the kernel's periodic coordinates, the noise floor, the lengthscale bounds.
        dtype, device: of the parameters and the data.
    """

    def __init__(
        self,
        inputs: torch.Tensor,
        targets: torch.Tensor,
        config: GPConfig,
        dtype: torch.dtype,
        device: torch.device | str,
    ) -> None:
        super().__init__()
        self.config = config
        self.input_dim = int(inputs.shape[1])
        self.num_outputs = int(targets.shape[1])
        if self.input_dim < 1 or self.num_outputs < 1:
            raise InputValidationError("inputs/targets: need at least one input and one output")
        periodic = tuple(int(p) for p in config.periodic)
        for p in periodic:
            if not 0 <= p < self.input_dim:
                raise InputValidationError(
                    f"periodic: index {p} out of range for d={self.input_dim}"
                )
        self.periodic = periodic
        self.period = V.check_positive(config.period, "period")
        self.n_images = V.check_int(config.n_images, "n_images", minimum=0) if periodic else 0
        V.check_positive(config.noise_floor, "noise_floor")
        self.noise_floor = float(config.noise_floor)
        batch = torch.Size([self.num_outputs])
        bounds = config.lengthscale_bounds
        lo, hi = (1e-4, 1e4) if bounds is None else bounds
        V.check_positive(lo, "lengthscale_bounds[0]")
        upper = torch.as_tensor(hi, dtype=torch.float64).expand(self.input_dim).clone()
        if not bool((upper > lo).all()):
            raise InputValidationError("lengthscale_bounds: need high > low")
        for p in periodic:
            # Omitted images weigh < 2 exp(-((2M + 1) P / 2)^2 / (2 ell^2)) (wrapped
            # differences): at ell <= P / 4 and M = 1 that is 3e-8, so the kernel is periodic
            # and positive definite to that accuracy (jitter escalation covers the rest).
            upper[p] = min(float(upper[p]), self.period / 4)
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
            self._batched(inputs),
            targets.transpose(0, 1).contiguous(),
            likelihood,
            covar,
            batch,
        )
        self.likelihood = likelihood
        self.to(dtype=dtype, device=device)
        self.model.eval()
        self.likelihood.eval()

    def _hyperparameters_changed(self) -> None:
        """Called after every write of the hyperparameters (subclasses drop their caches)."""

    def _data_moved(self) -> None:
        """Called after the data were moved to another device or dtype."""

    def _apply(self, fn, recurse=True):  # type: ignore[override]
        # ExactGP keeps its training data as plain attributes; move them with the module.
        super()._apply(fn, recurse)
        self.__dict__.pop("_param_tuple", None)
        model = self.model
        model.train_inputs = tuple(fn(t) for t in model.train_inputs)
        model.train_targets = fn(model.train_targets)
        self._data_moved()
        return self

    def _batched(self, x: torch.Tensor) -> torch.Tensor:
        """``n x d`` -> ``k x n x d`` (an expanded view)."""
        return x.unsqueeze(0).expand(self.num_outputs, *x.shape)

    # ------------------------------------------------------------------ data
    @property
    def inputs(self) -> torch.Tensor:
        """``n x d`` training inputs (a read-only view)."""
        return self.model.train_inputs[0][0]

    @property
    def targets(self) -> torch.Tensor:
        """``n x k`` training targets (a read-only view; change them through the GP's methods)."""
        return self.model.train_targets.transpose(0, 1)

    @property
    def num_data(self) -> int:
        """``n``."""
        return int(self.model.train_targets.shape[-1])

    @property
    def dtype(self) -> torch.dtype:
        return self.model.train_targets.dtype

    @property
    def device(self) -> torch.device:
        return self.model.train_targets.device

    # ------------------------------------------------------- hyperparameters
    @property
    def kernel(self) -> ScaleKernel:
        """The GPyTorch kernel (batch ``k``)."""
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

    def set_noise_floor(self, floor: float) -> None:
        """Move the lower bound of the noise variance to ``floor`` (> 0), lifting the noise to
        it where it is below (e.g. GP^v's floor following a learned reward's range,
        :func:`torchgpvi.learned_reward.follow_rewards`); a later hyperparameter round fits
        within the new floor.

        Raises:
            InputValidationError: naming ``noise_floor``.
        """
        V.check_positive(floor, "noise_floor")
        noise = self.likelihood.noise.detach().reshape(self.num_outputs).clone()
        self.noise_floor = float(floor)
        self.config = dataclasses.replace(self.config, noise_floor=self.noise_floor)
        constraint = GreaterThan(self.noise_floor).to(self.likelihood.noise)
        self.likelihood.noise_covar.register_constraint("raw_noise", constraint)
        self.set_hyperparameters(noise=noise.clamp_min(self.noise_floor * 1.01))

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
        self._hyperparameters_changed()

    def initialize_from_data(self) -> None:
        """Data-driven initial values: lengthscale = input std (1 if < 2 points; periodic
        coordinates capped at ``period / 4``), signal variance = target variance (1 if < 2
        points), noise = 1% of it (at least the floor). Guards tiny-data fits from collapse."""
        x, Y = self.inputs, self.targets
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

    # ----------------------------------------------------------------- fit
    def mll(self) -> torch.Tensor:
        """Exact marginal log likelihood per data point, summed over outputs (a scalar tensor)."""
        if self.num_data == 0:
            raise InputValidationError("inputs: the GP has no data; the likelihood is undefined")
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
        self,
        steps: int = 100,
        lr: float = 0.05,
        *,
        should_stop: Callable[[], bool] | None = None,
        optimizer: str = "adam",
    ) -> list[float]:
        """Maximise the exact marginal likelihood with Adam (or L-BFGS).

        Uses :class:`gpytorch.mlls.ExactMarginalLogLikelihood` (per output, priors counted once
        per output) summed over the outputs.

        Args:
            steps: Adam steps (L-BFGS iterations).
            lr: learning rate (L-BFGS: the first trial step of each strong-Wolfe line search;
                1 is the usual choice).
            should_stop: checked before every step; returning True ends the fit early.
            optimizer: ``"adam"`` or ``"lbfgs"`` (``torch.optim.LBFGS`` with a strong-Wolfe
                line search, run whole; it stops early at its own tolerances).

        Returns:
            The loss (negative MLL per data point, summed over outputs) before each Adam
            step, or at each L-BFGS function evaluation.
        """
        losses = list(self.fit_iter(steps, lr, should_stop=should_stop, optimizer=optimizer))
        return torch.stack(losses).tolist() if losses else []

    def fit_iter(
        self,
        steps: int = 100,
        lr: float = 0.05,
        *,
        should_stop: Callable[[], bool] | None = None,
        optimizer: str = "adam",
    ) -> Iterator[torch.Tensor]:
        """:meth:`fit` one step at a time: the caller may do other work between steps
        (the background learner takes queued transitions between slices of a round). An
        L-BFGS fit runs whole at the first ``next`` and then yields its losses.

        The arguments are checked at once; the steps run as the iterator is consumed, and
        consumed to the end it computes exactly what :meth:`fit` does. Between two steps the
        hyperparameters are those of the last step (the parameters have ``requires_grad``
        set until the iterator ends or is closed).

        Args:
            steps, lr, should_stop, optimizer: as for :meth:`fit`.

        Returns:
            An iterator of 0-dim loss tensors (before each step; no host sync with Adam).

        Raises:
            InputValidationError: naming ``steps``, ``lr`` or ``optimizer``, or when the GP
                has no data.
        """
        steps = V.check_int(steps, "steps", minimum=0)
        lr = V.check_positive(lr, "lr")
        if optimizer not in ("adam", "lbfgs"):
            raise InputValidationError(
                f"optimizer: expected one of 'adam', 'lbfgs', got {optimizer!r}"
            )
        if self.num_data == 0:
            raise InputValidationError("inputs: cannot fit a GP without data")
        if optimizer == "lbfgs":
            return self._lbfgs_steps(steps, lr, should_stop)
        return self._fit_steps(steps, lr, should_stop)

    def _lbfgs_steps(
        self, steps: int, lr: float, should_stop: Callable[[], bool] | None
    ) -> Iterator[torch.Tensor]:
        """L-BFGS for at most ``steps`` iterations in one ``LBFGS.step`` (the optimizer's
        own stopping rules end it earlier); yields the loss of every function evaluation
        afterwards (one slice: its curvature pairs live only inside the call)."""
        params = list(self.parameters())
        opt = torch.optim.LBFGS(params, lr=lr, max_iter=steps, line_search_fn="strong_wolfe")
        losses: list[torch.Tensor] = []

        def closure() -> torch.Tensor:
            opt.zero_grad(set_to_none=True)
            loss = -self.mll()
            loss.backward()
            losses.append(loss.detach())
            return loss

        with self._fitting(params):
            if steps and (should_stop is None or not should_stop()):
                with torch.enable_grad():
                    opt.step(closure)
            yield from losses

    def _fit_steps(
        self, steps: int, lr: float, should_stop: Callable[[], bool] | None
    ) -> Iterator[torch.Tensor]:
        params = list(self.parameters())
        opt = torch.optim.Adam(params, lr=lr)
        with self._fitting(params):
            for _ in range(steps):
                if should_stop is not None and should_stop():
                    break
                # grad mode is per thread: entered per step, never held across a yield
                with torch.enable_grad():
                    opt.zero_grad(set_to_none=True)
                    loss = -self.mll()
                    loss.backward()
                    opt.step()
                yield loss.detach()

    @contextlib.contextmanager
    def _fitting(self, params: list[nn.Parameter]) -> Iterator[None]:
        """While a fit runs: every parameter trainable; after it (however it ends), the
        flags and eval mode restored and the change announced."""
        flags = [p.requires_grad for p in params]
        for p in params:
            p.requires_grad_(True)
        try:
            yield
        finally:
            self.model.eval()
            self.likelihood.eval()
            for p, f in zip(params, flags):
                p.requires_grad_(f)
            self._hyperparameters_changed()
