"""Online GPs with sparse support sets (paper Section VI) and the eq. 9 projection.

An :class:`OnlineGP` owns a :class:`~torchgpvi.gp.GaussianProcess` over a *support set* that grows
only where the data are new:

* **Distance criterion.** A new input ``x'`` is added when its distance to every support point
  exceeds ``nu`` (the paper's ``min_i x_i^T x'`` is a typo for a distance). The default metric is
  the plain Euclidean distance in input space, optionally with fixed per-dimension ``scales``
  (``||(x' - x_i) / scales||``). Periodic coordinates use the wrapped difference. (Scaling by the
  *learned* lengthscales, as the paper suggests, starved the support set on scarce data, where
  the marginal likelihood stretches lengthscales until no point looks new: ``docs/history.md``.)
* **Capacity.** With ``capacity`` set, adding to a full set first removes existing support
  points (never the new ones): ``eviction="oldest"`` the oldest (recent data matter more for
  control when dynamics change, Section VI); ``"informative"`` those whose removal changes the
  posterior mean least by the leave-one-out score of :mod:`~torchgpvi.gp.eviction`.
* **Projection (eq. 9).** An observation that is not added moves the existing targets,
  ``y_D <- y_D + g (y' - mu(x'))``. The paper's literal gain ``g = k(X_D, x') / sigma_n^2``
  overshoots by about ``sigma_f^2 / sigma_n^2`` and diverges. The default, ``"posterior"``, uses
  ``g = k(X_D, x') / (k(x', x') + sigma_n^2)``, the gain of the posterior mean of the function at
  the support inputs given one observation of the residual under the prior; the residual at
  ``x'`` then contracts by ``1 - c`` with ``0 <= c < 1`` (derivation in ``docs/gp.md``).
  Only targets change; inputs and the number of points stay.
* **Incremental algebra.** Adding a point extends the Cholesky factor in ``O(n^2)``; a projection
  re-solves ``alpha`` with the existing factor in ``O(n^2)``. Dropping the oldest point
  refactorises (one LAPACK call, faster in practice than a column-by-column downdate at these
  sizes: see ``benchmarks/bench_online.py``).
* **Hyperparameters.** A :class:`~torchgpvi.gp.trainer.HyperparameterTrainer` round fits a
  private copy made from a :meth:`~OnlineGP.snapshot` and hands the result back
  (:meth:`~OnlineGP.use_trained`); the GP in use is never fitted in place.
* **Change events.** Every change of the support set goes through the GP, which tells its
  listeners (:meth:`~OnlineGP.add_listener`): ``m`` points appended, the ``r`` oldest evicted,
  (or any ``r`` removed), new targets, new hyperparameters (:mod:`~torchgpvi.gp.events`).

Shapes: targets and predictions always keep the output dimension (``n x k``, ``... x k``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError, NumericalError
from torchgpvi.gp.events import Change
from torchgpvi.gp.eviction import EVICTIONS, Eviction
from torchgpvi.gp.exact import GaussianProcess, Hyperparameters
from torchgpvi.gp.factor import Factor
from torchgpvi.gp.fixed_queries import FixedQueries
from torchgpvi.utils import wrap_periodic

__all__ = ["OnlineGP", "Snapshot"]

Projection = Literal["posterior", "literal", "none"]


@dataclass(frozen=True)
class Snapshot:
    """A consistent copy of an :class:`OnlineGP`'s state, taken under its lock.

    Attributes:
        inputs: ``n x d`` support inputs; targets: ``n x k`` support targets (copies).
        hyperparameters: the hyperparameters in use (detached copies).
        version: :attr:`OnlineGP.data_version` at the time.
        n_trained: hyperparameter sets applied from a trainer so far.
    """

    inputs: torch.Tensor
    targets: torch.Tensor
    hyperparameters: Hyperparameters
    version: int
    n_trained: int


class OnlineGP(nn.Module):
    """A GP whose support set grows online by a distance criterion, with eq. 9 projection.

    Args:
        input_dim: ``d``.
        num_outputs: ``k`` independent outputs (one hyperparameter set each).
        nu: distance threshold (>= 0); a point is added when farther than ``nu`` from every
            support point.
        capacity: maximum number of support points (``None``: unbounded); when full, existing
            points are removed before new ones are added, chosen by ``eviction``.
        eviction: ``"oldest"`` (first in, first out) or ``"informative"``: the existing points
            with the smallest leave-one-out score ``sum_k alpha_{k,i}^2 / [(K_k +
            sigma_n^2 I)^-1]_ii`` (:mod:`~torchgpvi.gp.eviction`), ties towards the oldest;
            ``r > 1`` at once (:meth:`add`): the ``r`` smallest scores of the set before
            removal. Costs a triangular inverse, ``O(k n^3 / 3)``, and one host
            synchronisation per eviction.
        scales: fixed per-dimension scales ``d`` for the Euclidean distance (default ones).
        projection: ``"posterior"`` (stable, default), ``"literal"`` (eq. 9 as printed) or
            ``"none"`` (non-added observations are dropped).
        periodic: indices of angle coordinates (wrapped distances, periodic kernel).
        noise_floor: lower bound of the noise variance.
        dtype, device: of the model and the support data.
        **gp_kwargs: further arguments of :class:`~torchgpvi.gp.GaussianProcess`.

    The support data are :attr:`inputs` (``n x d``) and :attr:`targets` (``n x k``).
    """

    def __init__(
        self,
        input_dim: int,
        num_outputs: int = 1,
        *,
        nu: float = 0.5,
        capacity: int | None = None,
        eviction: Eviction = "oldest",
        scales: Sequence[float] | torch.Tensor | None = None,
        projection: Projection = "posterior",
        periodic: Sequence[int] = (),
        noise_floor: float = 1e-6,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        **gp_kwargs: object,
    ) -> None:
        super().__init__()
        self.input_dim = V.check_int(input_dim, "input_dim", minimum=1)
        self.num_outputs = V.check_int(num_outputs, "num_outputs", minimum=1)
        self.nu = V.check_nonnegative(nu, "nu")
        self.capacity = None if capacity is None else V.check_int(capacity, "capacity", minimum=1)
        if eviction not in EVICTIONS:
            raise InputValidationError(
                f"eviction: expected one of {', '.join(map(repr, EVICTIONS))}, got {eviction!r}"
            )
        if projection not in ("posterior", "literal", "none"):
            raise InputValidationError(
                f"projection: expected 'posterior', 'literal' or 'none', got {projection!r}"
            )
        self.eviction: Eviction = eviction
        self.projection: Projection = projection
        self.periodic = tuple(int(p) for p in periodic)
        sc = torch.ones(self.input_dim, dtype=dtype, device=device)
        if scales is not None:
            sc = V.as_tensor(
                scales, "scales", dtype=dtype, device=device, ndim=1, last_dim=self.input_dim
            )
            if bool((sc <= 0).any()):
                raise InputValidationError("scales: must be > 0")
        self.register_buffer("scales", sc)
        self.gp = GaussianProcess(
            torch.zeros(0, self.input_dim, dtype=dtype, device=device),
            torch.zeros(0, self.num_outputs, dtype=dtype, device=device),
            periodic=self.periodic,
            noise_floor=noise_floor,
            **gp_kwargs,
        )
        # Hyperparameters are trained on a private copy (HyperparameterTrainer) or by an
        # explicit ``gp.fit``; frozen here, predictions use the cached factors even in grad mode.
        for p in self.gp.parameters():
            p.requires_grad_(False)
        self.n_added = 0
        self.n_projected = 0
        self.n_evicted = 0
        self.n_trained = 0  # hyperparameter sets used from a trainer
        self._version = 0  # bumps on every change of the support data

    # ------------------------------------------------------------------ data
    @property
    def inputs(self) -> torch.Tensor:
        """``n x d`` support inputs (a read-only view)."""
        return self.gp.inputs

    @property
    def targets(self) -> torch.Tensor:
        """``n x k`` support targets (a read-only view)."""
        return self.gp.targets

    def __len__(self) -> int:
        return self.gp.num_data

    @property
    def dtype(self) -> torch.dtype:
        return self.gp.dtype

    @property
    def device(self) -> torch.device:
        return self.gp.device

    @property
    def data_version(self) -> int:
        """Counter that changes whenever the support data change."""
        return self._version

    def hyperparameters(self) -> Hyperparameters:
        """The hyperparameters in use."""
        return self.gp.hyperparameters()

    def add_listener(self, listener: Callable[[Change], None]) -> None:
        """Call ``listener(change)`` after every change of the support set or hyperparameters.

        See :mod:`torchgpvi.gp.events`; bound methods are held weakly.
        """
        self.gp.add_listener(listener)

    def remove_listener(self, listener: Callable[[Change], None]) -> None:
        """Stop calling ``listener``."""
        self.gp.remove_listener(listener)

    # ------------------------------------------------------- hyperparameters
    def snapshot(self) -> Snapshot:
        """A copy of the support data and hyperparameters (what a training round fits)."""
        return Snapshot(
            self.gp.inputs.clone(),
            self.gp.targets.clone(),
            self.gp.hyperparameters(),
            self._version,
            self.n_trained,
        )

    def use_trained(self, state: dict[str, torch.Tensor]) -> None:
        """Use a trained GP ``state_dict`` (a training round's result) from now on."""
        self.gp.load_state_dict(state)
        self.n_trained += 1

    def hyperparameter_state(self) -> dict[str, torch.Tensor]:
        """The GP's ``state_dict`` (its hyperparameters, as :meth:`use_trained` takes them)."""
        return self.gp.state_dict()

    def set_hyperparameters(self, **values: object) -> None:
        """Set hyperparameters by name (:meth:`~torchgpvi.gp.model.SEKernelGP.set_hyperparameters`:
        ``lengthscale``, ``outputscale``, ``noise``)."""
        self.gp.set_hyperparameters(**values)  # type: ignore[arg-type]

    def mll(self) -> torch.Tensor:
        """The exact log marginal likelihood of the support data (0-dim)."""
        return self.gp.mll()

    # ------------------------------------------------------- what others read
    def factor(self) -> Factor:
        """The current :class:`~torchgpvi.gp.factor.Factor` (immutable; a new one on any change)."""
        return self.gp.factor()

    @property
    def input_version(self) -> int:
        """Changes whenever the support *inputs* change (not on new targets)."""
        return self.gp.input_version

    def fixed_queries(self, x: torch.Tensor) -> FixedQueries:
        """A :class:`~torchgpvi.gp.FixedQueries` of ``q x d`` inputs ``x`` on this GP: their
        query-side kernel quantities kept, following this GP's change events."""
        return FixedQueries(self.gp, x)

    def adopt(
        self,
        inputs: torch.Tensor,
        targets: torch.Tensor,
        factor: Factor,
        *,
        hyperparameters: dict[str, torch.Tensor] | None = None,
        counters: tuple[int, int, int, int] | None = None,
    ) -> None:
        """Hold a support set and its factorisation computed elsewhere (a learner process's
        publication): ``inputs`` ``n x d``, ``targets`` ``n x k``, their ``factor``; with
        ``hyperparameters`` (a ``state_dict``) loaded first, and ``counters``
        ``(n_added, n_projected, n_evicted, n_trained)`` taken over."""
        if hyperparameters is not None:
            self.gp.load_state_dict(hyperparameters)
        self.gp.adopt(inputs, targets, factor)
        if counters is not None:
            self.n_added, self.n_projected, self.n_evicted, self.n_trained = counters
        self._version += 1

    # ------------------------------------------------------------ criterion
    def _validate(self, x: object, y: object) -> tuple[torch.Tensor, torch.Tensor]:
        xt = V.as_tensor(x, "x", dtype=self.dtype, device=self.device)
        if xt.shape != (self.input_dim,):
            raise InputValidationError(
                f"x: expected shape ({self.input_dim},), got {tuple(xt.shape)}"
            )
        yt = V.as_tensor(y, "y", dtype=self.dtype, device=self.device)
        if self.num_outputs == 1 and yt.ndim == 0:
            yt = yt.reshape(1)
        if yt.shape != (self.num_outputs,):
            raise InputValidationError(
                f"y: expected shape ({self.num_outputs},), got {tuple(yt.shape)}"
            )
        return xt, yt

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """Distances of ``x`` (``... x d``) to every support point: ``... x n``."""
        diff = x.unsqueeze(-2) - self.gp.inputs  # ... x n x d
        diff = wrap_periodic(diff, self.periodic, self.gp.period)
        return (diff / self.scales).norm(dim=-1)

    def is_new(self, x: torch.Tensor) -> bool:
        """Whether the criterion would add ``x`` (``d``): no support point within ``nu``."""
        if len(self) == 0:
            return True
        return bool(self.distances(x).min() > self.nu)

    # ------------------------------------------------------------- observe
    def observe(self, x: object, y: object) -> bool:
        """Take one observation ``(x, y)``: add it, or project it onto the targets (eq. 9).

        Args:
            x: ``d`` input.
            y: ``k`` target (a scalar for one output).

        Returns:
            True if the point was added to the support set.

        Raises:
            InputValidationError: for a bad ``x`` or ``y``; nothing is changed then.
        """
        xt, yt = self._validate(x, y)
        if self.periodic:
            xt = wrap_periodic(xt, self.periodic, self.gp.period)
        if self.is_new(xt):
            self._add(xt, yt)
            return True
        if self.projection != "none":
            self._project(xt, yt)
        return False

    def add(self, x: object, y: object) -> None:
        """Add points unconditionally (e.g. preloaded support states); over ``capacity``,
        ``n + m - capacity`` existing points are removed first (by ``eviction``).

        Args:
            x: ``m x d``; y: ``m x k`` (an ``m`` vector for one output).
        """
        xt = V.as_tensor(
            x, "x", dtype=self.dtype, device=self.device, ndim=2, last_dim=self.input_dim
        )
        yt = V.as_tensor(y, "y", dtype=self.dtype, device=self.device)
        if self.num_outputs == 1 and yt.ndim == 1:
            yt = yt.unsqueeze(-1)
        if yt.shape != (xt.shape[0], self.num_outputs):
            raise InputValidationError(
                f"y: expected shape ({xt.shape[0]}, {self.num_outputs}), got {tuple(yt.shape)}"
            )
        if self.capacity is not None and xt.shape[0] > self.capacity:
            raise InputValidationError(f"x: {xt.shape[0]} points exceed capacity={self.capacity}")
        self._append(wrap_periodic(xt, self.periodic, self.gp.period), yt)

    def _add(self, xt: torch.Tensor, yt: torch.Tensor) -> None:
        self._append(xt.unsqueeze(0), yt.unsqueeze(0))

    def _append(self, X_new: torch.Tensor, Y_new: torch.Tensor) -> None:
        """Append ``m x d`` / ``m x k`` points, removing existing ones beyond ``capacity``."""
        m = X_new.shape[0]
        drop = 0 if self.capacity is None else max(0, len(self) + m - self.capacity)
        if drop:
            EVICTIONS[self.eviction].evict(self.gp, drop)
        self.n_evicted += drop
        self.gp.append_data(X_new, Y_new)
        self.n_added += m
        self._version += 1

    def projection_gain(self, x: torch.Tensor) -> torch.Tensor:
        """The gain ``g`` of eq. 9 at input ``x`` (``d``): ``k x n``.

        ``"posterior"``: ``k(X_D, x) / (k(x, x) + sigma_n^2)``; ``"literal"``:
        ``k(X_D, x) / sigma_n^2``.
        """
        c = self.gp.factor()
        kx = c.cross_kernel(x.unsqueeze(0))[:, 0, :]  # k x n
        if self.projection == "literal":
            return kx / c.noise.view(-1, 1)
        return kx / (c.prior_var + c.noise).view(-1, 1)

    def _project(self, xt: torch.Tensor, yt: torch.Tensor) -> None:
        with torch.no_grad():
            mean, _ = self.gp.predict(xt.unsqueeze(0))
            resid = yt - mean.reshape(self.num_outputs)  # k
            g = self.projection_gain(xt)  # k x n
            Y = self.gp.targets.transpose(0, 1) + g * resid.view(-1, 1)  # k x n
            if not bool(torch.isfinite(Y).all()):
                raise NumericalError(
                    f"eq. 9 projection ({self.projection!r}) diverged: targets became non-finite; "
                    "they were left unchanged (use projection='posterior')"
                )
        self.gp.set_targets(Y.transpose(0, 1))
        self.n_projected += 1
        self._version += 1

    # ---------------------------------------------------------- predictions
    @property
    def noise_floor(self) -> float:
        """The lower bound of the noise variance in use."""
        return self.gp.noise_floor

    def set_noise_floor(self, floor: float) -> None:
        """Move the noise variance's lower bound (:meth:`GaussianProcess.set_noise_floor
        <torchgpvi.gp.model.SEKernelGP.set_noise_floor>`; the noise is lifted to it)."""
        self.gp.set_noise_floor(floor)

    def predict(
        self, x: torch.Tensor, *, include_noise: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance: ``... x d`` -> ``(... x k, ... x k)``.

        See :meth:`GaussianProcess.predict`.
        """
        return self.gp.predict(x, include_noise=include_noise)

    def expected_mean(
        self,
        mu: torch.Tensor,
        var: torch.Tensor,
        *,
        n_images: int | None = None,
        cutoff: float = 0.0,
    ) -> torch.Tensor:
        """Moment-matched mean at ``x ~ N(mu, diag var)``: ``... x d`` (twice) -> ``... x k``.

        See :meth:`GaussianProcess.expected_mean` (``n_images`` and ``cutoff`` too).
        """
        return self.gp.expected_mean(mu, var, n_images=n_images, cutoff=cutoff)

    def expected_moments(
        self, mu: torch.Tensor, var: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact predictive mean and variance at ``x ~ N(mu, diag var)``: ``(... x k, ... x k)``.

        See :meth:`GaussianProcess.expected_moments`.
        """
        return self.gp.expected_moments(mu, var)

    def set_targets(self, targets: torch.Tensor) -> None:
        """Replace all support targets (``n x k``; an ``n`` vector for one output), keeping
        inputs and factors."""
        self.gp.set_targets(targets)
        self._version += 1

    # -------------------------------------------------------- serialisation
    def get_extra_state(self) -> dict[str, object]:
        return {
            "format": 1,
            "inputs": self.gp.inputs.clone(),
            "targets": self.gp.targets.clone(),
            "counters": torch.tensor(
                [self.n_added, self.n_projected, self.n_evicted, self.n_trained]
            ),
        }

    def set_extra_state(self, state: dict[str, object]) -> None:
        if not isinstance(state, dict) or state.get("format") != 1:
            raise InputValidationError("state: not an OnlineGP state of format 1")
        X, Y = state["inputs"], state["targets"]
        if not isinstance(X, torch.Tensor) or X.ndim != 2 or X.shape[1] != self.input_dim:
            raise InputValidationError("state: support inputs of the wrong shape")
        if not isinstance(Y, torch.Tensor) or Y.shape != (X.shape[0], self.num_outputs):
            raise InputValidationError("state: support targets of the wrong shape")
        self.gp.set_train_data(X.to(self.dtype), Y.to(self.dtype))
        self.n_added, self.n_projected, self.n_evicted, self.n_trained = (
            int(v) for v in state["counters"]
        )
        self._version += 1

    def extra_repr(self) -> str:
        return (
            f"input_dim={self.input_dim}, num_outputs={self.num_outputs}, nu={self.nu}, "
            f"capacity={self.capacity}, eviction={self.eviction!r}, "
            f"projection={self.projection!r}, "
            f"n={len(self)}"
        )
