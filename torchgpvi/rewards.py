"""Immediate rewards as functions of the state, with closed-form Gaussian expectations.

The Bellman backup of the paper (eq. 7) splits into two integrals; the first,

    I_R = E_{s' ~ N(mu, Sigma)}[R(s')],

has a closed form for polynomial and Gaussian-shaped rewards. This module provides both kinds as
:class:`torch.nn.Module` objects:

* :class:`QuadraticReward`, ``r(s) = -(s - t)^T W (s - t)`` (the paper's ``-s^2`` for the pendulum
  and ``-d^2`` for the blimp), with ``E[r] = -((mu - t)^T W (mu - t) + tr(W Sigma))``;
* :class:`SaturatingReward`, ``r(s) = exp(-1/2 (s - t)^T W (s - t))`` (PILCO's cost, bounded in
  ``[0, 1]``), with ``E[r] = |I + Sigma W|^-1/2 exp(-1/2 (mu - t)^T W (I + Sigma W)^-1 (mu - t))``.

Shapes follow one convention: states ``s`` and means ``mu`` are ``... x d``; ``var`` is either
``... x d`` (a *diagonal* covariance, the paper's case: the dynamics GP has independent outputs)
or ``... x d x d`` (a full covariance). Which one is meant is decided by ``var.ndim`` relative to
``mu.ndim`` (equal: diagonal; one more: full), never by guessing from sizes. Leading batch
dimensions broadcast; results are ``...``. With a diagonal ``W`` and a diagonal covariance both
expectations are a few elementwise operations and one ``... x d`` by ``d`` product (no ``d x d``
matrix is built), since the agent calls them on every support state and action at every control
step. :class:`QuadraticReward` stays that cheap with a full ``W``; :class:`SaturatingReward` with
a full ``W`` or a full covariance factors one ``d x d`` matrix per batch element (a batched
Cholesky, about ten times slower on CPU for ``d = 2``).

Periodic coordinates (angles). For a coordinate listed in ``periodic`` the reward uses the
*wrapped* difference ``wrap(s_i - t_i)`` in ``[-pi, pi)``, so an angle of ``2 pi + 0.1`` earns what
``0.1`` earns. The expectation wraps the mean difference, ``wrap(mu_i - t_i)``, and then integrates
the *unwrapped* reward over the Gaussian. This is exact up to the Gaussian's mass beyond
``+-pi`` of the target, where the true reward is that of the wrapped sample. For a diagonal ``W``
and a diagonal covariance the error per periodic coordinate ``i`` is bounded as follows (let
``x ~ N(m, sigma^2)`` with ``m = wrap(mu_i - t_i)``, ``u = (|x| - pi)_+``, and note
``x^2 - wrap(x)^2 <= 4 pi u + u^2``):

* :class:`QuadraticReward` is *pessimistic* (never above the wrapped-sample expectation) by at most
  ``w_i (4 pi E[u] + E[u^2]) <= w_i (sqrt(8 pi) sigma + sigma^2 / 2) + O(exp(-pi^2 / (2 sigma^2)))``
  (about ``5.01 w_i sigma``). The worst case, a mean exactly at ``+-pi`` from the target, attains
  ``sqrt(8 pi) w_i sigma`` to first order; when the mean is ``delta`` away from the wrap point the
  error decays like ``4 pi w_i sigma phi(delta / sigma)``, i.e. it is negligible unless the
  Gaussian straddles the wrap point.
* :class:`SaturatingReward` is also pessimistic, by at most ``2 sqrt(w_i / e) E[u]
  <= sqrt(2 w_i / (pi e)) sigma`` per coordinate (the reward is ``sqrt(w_i / e)``-Lipschitz and a
  product of factors in ``[0, 1]``, so the per-coordinate errors add). To first order in
  ``sigma``, with the mean at the wrap point, the error is ``sqrt(2 pi) w_i exp(-w_i pi^2 / 2)
  sigma``, which is tiny unless the reward is wide (``w_i pi^2`` of order 1).

Measured by Monte Carlo (4e5 samples, one coordinate, mean at the wrap point, ``sigma`` from 0.05
to 1, ``w_i`` 0.5 and 2): the quadratic error is 0.91-0.99 of its bound; the saturating one at most
0.37 of its bound (0.03 for ``w_i = 2``). Both bounds are also checked in
``tests/test_rewards.py``. With a full ``W`` or a full covariance the same wrapping is applied; the
error is again confined to the mass beyond the wrap point, but no simple bound is stated. In
short: the expectation is accurate when the standard deviation of each periodic coordinate is
small compared with ``pi``, or when its mean is far from the point opposite the target.

Weights and targets are buffers (moved by ``.to()``, saved in ``state_dict``, never trained).
Everything is plain autograd: gradients w.r.t. ``s``, ``mu`` and ``var`` are checked with
``gradcheck`` in the tests.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch
from torch import nn

from torchgpvi import settings
from torchgpvi._validation import as_tensor, check_int
from torchgpvi.errors import InputValidationError

__all__ = ["QuadraticReward", "Reward", "SaturatingReward"]

_TWO_PI = 2.0 * math.pi

_ArrayLike = torch.Tensor | Sequence[float] | Sequence[Sequence[float]] | float


def _check_periodic(periodic: Sequence[int], dim: int) -> tuple[int, ...]:
    """Validate the periodic coordinate indices; return them sorted and non-negative."""
    if isinstance(periodic, (str, bytes)) or not isinstance(periodic, Sequence):
        raise InputValidationError(f"periodic: expected a sequence of ints, got {periodic!r}")
    out = []
    for i in periodic:
        j = check_int(i, "periodic")
        if not -dim <= j < dim:
            raise InputValidationError(
                f"periodic: index {j} out of range for a {dim}-dimensional state"
            )
        out.append(j % dim)
    if len(set(out)) != len(out):
        raise InputValidationError(f"periodic: repeated index in {tuple(periodic)}")
    return tuple(sorted(out))


class Reward(nn.Module, ABC):
    """A reward ``r(s)`` of the state and its expectation under a Gaussian state.

    Subclasses implement :meth:`forward` and :meth:`expected`.

    Attributes:
        dim: the state dimension ``d``.
        periodic: sorted indices of the periodic (angle, period ``2 pi``) coordinates.
        validate_args: when true (the default), :meth:`forward` and :meth:`expected` check their
            inputs' values (finite, nonnegative variances); this costs one host synchronisation
            per call. The checks also need :class:`torchgpvi.settings.validate_inputs` to be on
            (its default), so ``with settings.validate_inputs(False):`` turns them off for a
            block. Shapes are always checked.
    """

    periodic: tuple[int, ...]
    periodic_mask: torch.Tensor

    def __init__(
        self,
        dim: int,
        periodic: Sequence[int] = (),
        *,
        device: torch.device | str | None = None,
        validate_args: bool = True,
    ) -> None:
        """Set up the state dimension and the periodic coordinates.

        Args:
            dim: the state dimension ``d`` (>= 1).
            periodic: indices of the periodic coordinates (negative indices allowed).
            device: device of the buffers.
            validate_args: see the class attributes.

        Raises:
            InputValidationError: naming ``dim`` or ``periodic``.
        """
        super().__init__()
        self.dim = check_int(dim, "dim", minimum=1)
        self.periodic = _check_periodic(periodic, self.dim)
        mask = torch.zeros(self.dim, dtype=torch.bool, device=device)
        mask[list(self.periodic)] = True
        self.register_buffer("periodic_mask", mask, persistent=False)
        self.validate_args = bool(validate_args)

    @abstractmethod
    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The reward of states ``s`` (``... x d``); returns ``...``."""

    def reward(self, s: torch.Tensor) -> torch.Tensor:
        """Alias of ``self(s)`` (runs the module's hooks)."""
        return self(s)

    @abstractmethod
    def expected(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``E[r(s)]`` for ``s ~ N(mu, var)``; see the module docstring for the shapes."""

    @property
    def bounds(self) -> tuple[float, float]:
        """``(inf r, sup r)`` over all states (may be infinite); used to bound values."""
        return (-math.inf, math.inf)

    @property
    def _validating(self) -> bool:
        """Whether value checks run now (``validate_args`` and the global setting)."""
        return self.validate_args and bool(settings.validate_inputs.value())

    def wrap(self, diff: torch.Tensor) -> torch.Tensor:
        """Wrap the periodic coordinates of a state difference into ``[-pi, pi)``.

        Args:
            diff: ``... x d`` differences ``s - target``.

        Returns:
            ``... x d``, out of place; ``diff`` itself when there are no periodic coordinates.
        """
        if not self.periodic:
            return diff
        # Same result as ``torchgpvi.utils.wrap_angle`` (up to rounding) at half its cost on CPU:
        # this runs on every support state and action at every control step.
        wrapped = diff - _TWO_PI * torch.floor((diff + math.pi) * (1.0 / _TWO_PI))
        return torch.where(self.periodic_mask, wrapped, diff)


class _WeightedReward(Reward):
    """Shared handling of the weight matrix ``W`` and the target ``t``."""

    weights: torch.Tensor
    target: torch.Tensor
    weights_sqrt: torch.Tensor

    def __init__(
        self,
        weights: _ArrayLike,
        target: _ArrayLike | None = None,
        periodic: Sequence[int] = (),
        *,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        validate_args: bool = True,
    ) -> None:
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise InputValidationError(f"dtype: expected a floating torch.dtype, got {dtype!r}")
        dev = torch.device("cpu") if device is None else torch.device(device)
        w = as_tensor(weights, "weights", dtype=torch.float64, device=dev, ndim=(1, 2))
        d = w.shape[0]
        if d == 0:
            raise InputValidationError("weights: must not be empty")
        if w.ndim == 1:
            if bool((w < 0).any()):
                raise InputValidationError(
                    f"weights: diagonal weights must be >= 0, got {w.tolist()}"
                )
            w_sqrt = w.sqrt()
        else:
            if w.shape != (d, d):
                raise InputValidationError(
                    f"weights: a weight matrix must be square, got shape {tuple(w.shape)}"
                )
            scale = max(1.0, float(w.abs().max()))
            if float((w - w.mT).abs().max()) > 1e-8 * scale:
                raise InputValidationError("weights: the weight matrix must be symmetric")
            w = 0.5 * (w + w.mT)
            evals, evecs = torch.linalg.eigh(w)
            if float(evals.min()) < -1e-8 * scale:
                raise InputValidationError(
                    "weights: the weight matrix must be positive semi-definite, smallest "
                    f"eigenvalue {float(evals.min()):.3g}"
                )
            w_sqrt = (evecs * evals.clamp_min(0.0).sqrt()) @ evecs.mT
        if target is None:
            t = torch.zeros(d, dtype=torch.float64, device=dev)
        else:
            t = as_tensor(target, "target", dtype=torch.float64, device=dev, ndim=1, last_dim=d)
        super().__init__(d, periodic, device=dev, validate_args=validate_args)
        self.register_buffer("weights", w.to(dtype))
        self.register_buffer("target", t.to(dtype))
        # The symmetric square root W^{1/2}; derived from ``weights``, so it is not saved but
        # recomputed after ``load_state_dict``.
        self.register_buffer("weights_sqrt", w_sqrt.to(dtype), persistent=False)
        self.register_load_state_dict_post_hook(_recompute_sqrt)

    @property
    def diagonal(self) -> bool:
        """Whether ``W`` is diagonal (given as a vector of ``d`` weights)."""
        return self.weights.ndim == 1

    @property
    def weight_matrix(self) -> torch.Tensor:
        """``W`` as a ``d x d`` matrix."""
        return torch.diag(self.weights) if self.diagonal else self.weights

    def extra_repr(self) -> str:
        kind = "diagonal" if self.diagonal else "full"
        return f"dim={self.dim}, weights={kind}, periodic={self.periodic}"

    def _ones(self, like: torch.Tensor) -> torch.Tensor:
        """``d`` ones: sums over the last dimension as ``x @ ones`` (a BLAS call; on CPU much
        faster than ``x.sum(-1)`` for the tiny ``d`` of a state)."""
        return torch.ones(self.dim, dtype=like.dtype, device=like.device)

    # -- input handling --------------------------------------------------------------------------

    def _input(self, x: object, name: str) -> torch.Tensor:
        """A floating tensor on the reward's device with last dimension ``d``."""
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            if x.device != self.weights.device:
                raise InputValidationError(
                    f"{name}: is on {x.device} but the reward is on {self.weights.device}; "
                    "move one of them (e.g. reward.to(device))"
                )
            t = x
        else:
            t = as_tensor(
                x, name, dtype=self.weights.dtype, device=self.weights.device, finite=False
            )
        if t.ndim == 0 or t.shape[-1] != self.dim:
            raise InputValidationError(
                f"{name}: expected shape (..., {self.dim}), got {tuple(t.shape)}"
            )
        return t

    def _state_diff(self, s: object) -> torch.Tensor:
        """Validated, wrapped ``s - t`` (``... x d``) in the input's dtype."""
        s = self._input(s, "s")
        if self._validating and not bool(_finite_flag(s)) and not bool(torch.isfinite(s).all()):
            raise InputValidationError("s: contains NaN or inf")
        return self.wrap(s - self.target.to(s.dtype))

    def _moments(self, mu: object, var: object) -> tuple[torch.Tensor, torch.Tensor, bool]:
        """Validate ``mu``/``var``; return the wrapped mean difference, ``var``, and ``full``."""
        mu = self._input(mu, "mu")
        if isinstance(var, torch.Tensor) and var.is_floating_point():
            if var.device != mu.device:
                raise InputValidationError(f"var: is on {var.device} but mu is on {mu.device}")
        else:
            var = as_tensor(var, "var", dtype=mu.dtype, device=mu.device, finite=False)
        d = self.dim
        if var.ndim == mu.ndim and var.shape[-1] == d:
            full, batch, diag = False, var.shape[:-1], var
        elif var.ndim == mu.ndim + 1 and var.shape[-2:] == (d, d):
            full, batch, diag = True, var.shape[:-2], var.diagonal(dim1=-2, dim2=-1)
        else:
            raise InputValidationError(
                f"var: expected shape {(*mu.shape[:-1], d)} (diagonal covariance) or "
                f"{(*mu.shape[:-1], d, d)} (full covariance), up to broadcasting of the batch "
                f"dimensions, for mu of shape {tuple(mu.shape)}; got {tuple(var.shape)}"
            )
        try:
            torch.broadcast_shapes(mu.shape[:-1], batch)
        except RuntimeError as exc:
            raise InputValidationError(
                f"var: batch shape {tuple(batch)} does not broadcast with mu's "
                f"{tuple(mu.shape[:-1])}"
            ) from exc
        if self._validating:
            nonneg = diag.min() >= 0 if diag.numel() else torch.ones((), dtype=torch.bool)
            ok = torch.stack(
                [_finite_flag(mu), _finite_flag(var), nonneg.to(mu.device)]
            ).tolist()  # one host sync
            if not ok[0] and not bool(torch.isfinite(mu).all()):
                raise InputValidationError("mu: contains NaN or inf")
            if not ok[1] and not bool(torch.isfinite(var).all()):
                raise InputValidationError("var: contains NaN or inf")
            if not ok[2]:
                raise InputValidationError("var: variances must be >= 0")
        if full:
            var = 0.5 * (var + var.mT)
        dtype = torch.promote_types(mu.dtype, var.dtype)
        m = self.wrap(mu.to(dtype) - self.target.to(dtype))
        return m, var.to(dtype), full


def _finite_flag(x: torch.Tensor) -> torch.Tensor:
    """A 0-dim bool tensor, true when ``x`` is certainly finite (no host sync).

    ``isfinite(x.sum())`` is one cheap full reduction; it is false for any NaN/inf but also when
    the sum of finite values overflows, so a false flag must be confirmed elementwise.
    """
    if x.numel() == 0:
        return torch.ones((), dtype=torch.bool, device=x.device)
    return torch.isfinite(x.sum())


def _recompute_sqrt(module: nn.Module, incompatible_keys: object) -> None:
    """``load_state_dict`` post-hook: refresh ``weights_sqrt`` from the loaded ``weights``."""
    if not isinstance(module, _WeightedReward):  # pragma: no cover - registered on those only
        return
    with torch.no_grad():
        w = module.weights.to(torch.float64)
        if w.ndim == 1:
            w_sqrt = w.clamp_min(0.0).sqrt()
        else:
            evals, evecs = torch.linalg.eigh(0.5 * (w + w.mT))
            w_sqrt = (evecs * evals.clamp_min(0.0).sqrt()) @ evecs.mT
        module.weights_sqrt = w_sqrt.to(module.weights.dtype)


class QuadraticReward(_WeightedReward):
    """``r(s) = -(s - t)^T W (s - t)``, with periodic coordinates of ``s - t`` wrapped.

    The expectation under ``s ~ N(mu, Sigma)`` is
    ``-((mu - t)^T W (mu - t) + tr(W Sigma))`` (exact for non-periodic coordinates; see the module
    docstring for the periodic error bound, about ``5 w_i sigma_i`` at worst).

    Example:
        The paper's pendulum reward ``-s^2`` with the angle as coordinate 0::

            reward = QuadraticReward([1.0, 1.0], periodic=(0,))
            reward.expected(mu, var)  # mu, var: n x 2 -> n

    Args:
        weights: ``d`` nonnegative diagonal weights, or a ``d x d`` symmetric positive
            semi-definite matrix ``W``.
        target: ``d`` target state ``t``; zeros by default.
        periodic: indices of the angle coordinates (period ``2 pi``).
        dtype: floating dtype of the buffers (``float64`` by default; follows ``.to()``).
        device: device of the buffers.
        validate_args: check input values on every call (one host sync); shapes are always
            checked.

    Raises:
        InputValidationError: naming ``weights``, ``target``, ``periodic`` or ``dtype``.
    """

    @property
    def bounds(self) -> tuple[float, float]:
        """``(-inf, 0)``: the reward is never positive (0 at the target)."""
        return (-math.inf, 0.0)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The reward of states.

        Args:
            s: ``... x d`` states (floating tensor on the reward's device, or array-like).

        Returns:
            ``...`` rewards (``<= 0``) in the dtype of ``s``.

        Raises:
            InputValidationError: naming ``s``.
        """
        diff = self._state_diff(s)
        w = self.weights.to(diff.dtype)
        if self.diagonal:
            return -(diff.square() @ w)
        return -(((diff @ w) * diff) @ self._ones(diff))

    def expected(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``E[r(s)]`` for ``s ~ N(mu, Sigma)`` (the paper's ``I_R``).

        Args:
            mu: ``... x d`` means.
            var: ``... x d`` variances (diagonal ``Sigma``) or ``... x d x d`` covariances (only
                their symmetric part is used; assumed positive semi-definite).

        Returns:
            ``...`` expected rewards (batch dimensions of ``mu`` and ``var`` broadcast).

        Raises:
            InputValidationError: naming ``mu`` or ``var``.
        """
        m, var, full = self._moments(mu, var)
        w = self.weights.to(m.dtype)
        if self.diagonal:
            if not full:  # the hot path: one fused product
                return -((m.square() + var) @ w)
            return -((m.square() + var.diagonal(dim1=-2, dim2=-1)) @ w)
        quad = ((m @ w) * m) @ self._ones(m)
        trace = var.flatten(-2) @ w.flatten() if full else var @ w.diagonal()
        return -(quad + trace)


class SaturatingReward(_WeightedReward):
    """``r(s) = exp(-1/2 (s - t)^T W (s - t))`` in ``[0, 1]``, periodic coordinates wrapped.

    The expectation under ``s ~ N(mu, Sigma)`` is
    ``|I + Sigma W|^-1/2 exp(-1/2 (mu - t)^T W (I + Sigma W)^-1 (mu - t))``. It is evaluated in the
    symmetric form ``|I + B|^-1/2 exp(-1/2 z^T (I + B)^-1 z)`` with ``B = W^1/2 Sigma W^1/2`` and
    ``z = W^1/2 (mu - t)``, which needs no inverse of ``W`` (singular ``W`` is fine) and one
    Cholesky factor of a matrix ``>= I``. With diagonal ``W`` and diagonal ``Sigma`` it reduces to
    ``exp(-1/2 sum_i [w_i m_i^2 / (1 + w_i v_i) + log(1 + w_i v_i)])``, elementwise.

    Args:
        weights: ``d`` nonnegative diagonal weights (inverse squared widths), or a ``d x d``
            symmetric positive semi-definite matrix ``W``.
        target: ``d`` target state ``t``; zeros by default.
        periodic: indices of the angle coordinates (period ``2 pi``).
        dtype: floating dtype of the buffers (``float64`` by default; follows ``.to()``).
        device: device of the buffers.
        validate_args: check input values on every call (one host sync); shapes are always
            checked.

    Raises:
        InputValidationError: naming ``weights``, ``target``, ``periodic`` or ``dtype``.
    """

    @property
    def bounds(self) -> tuple[float, float]:
        """``(0, 1)``."""
        return (0.0, 1.0)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """The reward of states.

        Args:
            s: ``... x d`` states (floating tensor on the reward's device, or array-like).

        Returns:
            ``...`` rewards in ``[0, 1]`` in the dtype of ``s``.

        Raises:
            InputValidationError: naming ``s``.
        """
        diff = self._state_diff(s)
        w = self.weights.to(diff.dtype)
        if self.diagonal:
            quad = diff.square() @ w
        else:
            quad = ((diff @ w) * diff) @ self._ones(diff)
        return torch.exp(-0.5 * quad)

    def expected(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """``E[r(s)]`` for ``s ~ N(mu, Sigma)`` (the paper's ``I_R``).

        Args:
            mu: ``... x d`` means.
            var: ``... x d`` variances (diagonal ``Sigma``) or ``... x d x d`` covariances (only
                their symmetric part is used; must be positive semi-definite).

        Returns:
            ``...`` expected rewards in ``[0, 1]`` (batch dimensions of ``mu`` and ``var``
            broadcast).

        Raises:
            InputValidationError: naming ``mu`` or ``var`` (a full ``var`` for which
                ``I + W^1/2 Sigma W^1/2`` is not positive definite is reported when
                ``validate_args`` is set; otherwise the result is NaN).
        """
        m, var, full = self._moments(mu, var)
        dtype = m.dtype
        if self.diagonal and not full:
            w = self.weights.to(dtype)
            wv = w * var
            terms = w * m.square() / (1.0 + wv) + torch.log1p(wv)
            return torch.exp(-0.5 * (terms @ self._ones(terms)))
        sq = self.weights_sqrt.to(dtype)
        if self.diagonal:  # then var is full
            z = m * sq
            b = sq.unsqueeze(-1) * var * sq
        else:
            z = m @ sq
            b = sq @ var @ sq if full else (sq * var.unsqueeze(-2)) @ sq
        eye = torch.eye(self.dim, dtype=dtype, device=m.device)
        chol, info = torch.linalg.cholesky_ex(b + eye)
        if self._validating and bool((info != 0).any()):
            raise InputValidationError(
                "var: I + W^1/2 var W^1/2 is not positive definite (var is not a covariance)"
            )
        batch = torch.broadcast_shapes(z.shape[:-1], chol.shape[:-2])
        y = torch.linalg.solve_triangular(
            chol.expand(*batch, self.dim, self.dim),
            z.expand(*batch, self.dim).unsqueeze(-1),
            upper=False,
        ).squeeze(-1)
        ones = self._ones(y)
        logdet = 2.0 * (chol.diagonal(dim1=-2, dim2=-1).log() @ ones)
        return torch.exp(-0.5 * (y.square() @ ones + logdet))
