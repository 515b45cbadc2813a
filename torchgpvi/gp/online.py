"""Online GPs with sparse support sets (paper Section VI) and the eq. 9 projection.

An :class:`OnlineGP` owns a :class:`~torchgpvi.gp.GaussianProcess` over a *support set* that grows
only where the data are new:

* **Distance criterion.** A new input ``x'`` is added when its distance to every support point
  exceeds ``nu`` (the paper's ``min_i x_i^T x'`` is a typo for a distance). The default metric is
  the plain Euclidean distance in input space, optionally with fixed per-dimension ``scales``
  (``||(x' - x_i) / scales||``); ``distance="lengthscale"`` scales by the *learned* lengthscales
  as the paper suggests (smallest over the outputs). The latter is kept for comparison only: on
  scarce data the marginal likelihood stretches lengthscales until no point looks new, and the
  support set starves. Periodic coordinates use the wrapped difference.
* **Capacity.** With ``capacity`` set, adding to a full set first drops the *oldest* support
  point: recent data matter more for control when dynamics change (Section VI).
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
* **Threads.** Hyperparameters may be trained by a
  :class:`~torchgpvi.gp.trainer.HyperparameterTrainer` in another thread, which works on a
  snapshot and *offers* new hyperparameters; they are swapped in at the start of this object's
  next call, in the caller's thread, so a prediction sees one set or the other, never a mix.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError, NumericalError, TorchGPVIWarning
from torchgpvi.gp.exact import GaussianProcess, Hyperparameters
from torchgpvi.utils import wrap_periodic

__all__ = ["OnlineGP"]

Distance = Literal["euclidean", "lengthscale"]
Projection = Literal["posterior", "literal", "none"]


class OnlineGP(nn.Module):
    """A GP whose support set grows online by a distance criterion, with eq. 9 projection.

    Args:
        input_dim: ``d``.
        output_dim: ``k`` independent outputs (one hyperparameter set each).
        nu: distance threshold (>= 0); a point is added when farther than ``nu`` from every
            support point.
        capacity: maximum number of support points (``None``: unbounded); when full, the
            oldest point is dropped before a new one is added.
        distance: ``"euclidean"`` (default) or ``"lengthscale"`` (see the module docs).
        scales: fixed per-dimension scales ``d`` for the Euclidean distance (default ones).
        projection: ``"posterior"`` (stable, default), ``"literal"`` (eq. 9 as printed) or
            ``"none"`` (non-added observations are dropped).
        periodic: indices of angle coordinates (wrapped distances, periodic kernel).
        noise_floor: lower bound of the noise variance.
        dtype, device: of the model and the support data.
        **gp_kwargs: further arguments of :class:`~torchgpvi.gp.GaussianProcess`.

    The support data are :attr:`inputs` (``n x d``) and :attr:`targets` (``n x k``, or ``n``
    when ``output_dim == 1``).
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int = 1,
        *,
        nu: float = 0.5,
        capacity: int | None = None,
        distance: Distance = "euclidean",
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
        self.output_dim = V.check_int(output_dim, "output_dim", minimum=1)
        self.nu = V.check_nonnegative(nu, "nu")
        self.capacity = None if capacity is None else V.check_int(capacity, "capacity", minimum=1)
        if distance not in ("euclidean", "lengthscale"):
            raise InputValidationError(
                f"distance: expected 'euclidean' or 'lengthscale', got {distance!r}"
            )
        if projection not in ("posterior", "literal", "none"):
            raise InputValidationError(
                f"projection: expected 'posterior', 'literal' or 'none', got {projection!r}"
            )
        self.distance: Distance = distance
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
        k = self.output_dim
        y0 = (
            torch.zeros(0, dtype=dtype, device=device)
            if k == 1
            else torch.zeros(0, k, dtype=dtype, device=device)
        )
        self.gp = GaussianProcess(
            torch.zeros(0, self.input_dim, dtype=dtype, device=device),
            y0,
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
        self.n_trained = 0  # hyperparameter sets applied from a trainer
        self._version = 0  # bumps on every change of the support data
        self._lock = threading.Lock()  # guards the support data against snapshot readers
        self._pending: dict[str, torch.Tensor] | None = None
        self._pending_lock = threading.Lock()
        self._trainer_failure: BaseException | None = None

    # ------------------------------------------------------------------ data
    @property
    def inputs(self) -> torch.Tensor:
        """``n x d`` support inputs."""
        return self.gp.train_x

    @property
    def targets(self) -> torch.Tensor:
        """``n x k`` support targets (``n`` for one output)."""
        return self.gp.train_y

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
        self._sync()
        return self.gp.hyperparameters()

    # ------------------------------------------------------------ threading
    def snapshot(self) -> tuple[torch.Tensor, torch.Tensor, int]:
        """A consistent copy of the support data: ``(n x d, n x k or n, version)``.

        Safe to call from another thread.
        """
        with self._lock:
            return self.gp.train_x.clone(), self.gp.train_y.clone(), self._version

    def offer_hyperparameters(self, state: dict[str, torch.Tensor]) -> None:
        """Offer a GP ``state_dict`` (from any thread); it is applied at the next call."""
        with self._pending_lock:
            self._pending = state

    def report_trainer_failure(self, exc: BaseException) -> None:
        """Called by a trainer thread that died; warned about once at the next call."""
        self._trainer_failure = exc

    def _sync(self) -> None:
        """Apply offered hyperparameters (in the caller's thread) and report trainer failures."""
        if self._pending is not None:
            with self._pending_lock:
                state, self._pending = self._pending, None
            if state is not None:
                with self._lock:
                    self.gp.load_state_dict(state)
                    self.n_trained += 1
        if self._trainer_failure is not None:
            exc, self._trainer_failure = self._trainer_failure, None
            warnings.warn(
                f"background hyperparameter training failed ({type(exc).__name__}: {exc}); "
                "keeping the last good hyperparameters",
                TorchGPVIWarning,
                stacklevel=3,
            )

    # ------------------------------------------------------------ criterion
    def _validate(self, x: object, y: object) -> tuple[torch.Tensor, torch.Tensor]:
        xt = V.as_tensor(x, "x", dtype=self.dtype, device=self.device)
        if xt.shape != (self.input_dim,):
            raise InputValidationError(
                f"x: expected shape ({self.input_dim},), got {tuple(xt.shape)}"
            )
        yt = V.as_tensor(y, "y", dtype=self.dtype, device=self.device)
        if self.output_dim == 1 and yt.ndim == 0:
            yt = yt.reshape(1)
        if yt.shape != (self.output_dim,):
            raise InputValidationError(
                f"y: expected shape ({self.output_dim},), got {tuple(yt.shape)}"
            )
        return xt, yt

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """Distances of ``x`` (``... x d``) to every support point: ``... x n``."""
        diff = x.unsqueeze(-2) - self.gp.train_x  # ... x n x d
        diff = wrap_periodic(diff, self.periodic, self.gp.period)
        if self.distance == "lengthscale":
            scale = self.gp.hyperparameters().lengthscale.min(dim=0).values
        else:
            scale = self.scales
        return (diff / scale).norm(dim=-1)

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
        self._sync()
        if self.periodic:
            xt = wrap_periodic(xt, self.periodic, self.gp.period)
        if self.is_new(xt):
            self._add(xt, yt)
            return True
        if self.projection != "none":
            self._project(xt, yt)
        return False

    def add(self, x: object, y: object) -> None:
        """Add points unconditionally (e.g. preloaded support states).

        Args:
            x: ``m x d``; y: ``m x k`` (``m`` for one output).
        """
        xt = V.as_tensor(
            x, "x", dtype=self.dtype, device=self.device, ndim=2, last_dim=self.input_dim
        )
        yt = V.as_tensor(y, "y", dtype=self.dtype, device=self.device)
        if self.output_dim == 1 and yt.ndim == 1:
            yt = yt.unsqueeze(-1)
        if yt.shape != (xt.shape[0], self.output_dim):
            raise InputValidationError(
                f"y: expected shape ({xt.shape[0]}, {self.output_dim}), got {tuple(yt.shape)}"
            )
        if self.capacity is not None and xt.shape[0] > self.capacity:
            raise InputValidationError(f"x: {xt.shape[0]} points exceed capacity={self.capacity}")
        self._sync()
        self._append(wrap_periodic(xt, self.periodic, self.gp.period), yt)

    def _fmt(self, Y: torch.Tensor) -> torch.Tensor:
        """``m x k`` -> the GP's target layout."""
        return Y[:, 0] if self.output_dim == 1 else Y

    def _add(self, xt: torch.Tensor, yt: torch.Tensor) -> None:
        self._append(xt.unsqueeze(0), yt.unsqueeze(0))

    def _append(self, X_new: torch.Tensor, Y_new: torch.Tensor) -> None:
        """Append ``m x d`` / ``m x k`` points, dropping the oldest beyond ``capacity``."""
        m = X_new.shape[0]
        with self._lock:
            drop = 0 if self.capacity is None else max(0, len(self) + m - self.capacity)
            if drop:
                self.gp.drop_first(drop)
                self.n_evicted += drop
            self.gp.append_data(X_new, self._fmt(Y_new))
            self.n_added += m
            self._version += 1

    def projection_gain(self, x: torch.Tensor) -> torch.Tensor:
        """The gain ``g`` of eq. 9 at input ``x`` (``d``): ``k x n``.

        ``"posterior"``: ``k(X_D, x) / (k(x, x) + sigma_n^2)``; ``"literal"``:
        ``k(X_D, x) / sigma_n^2``.
        """
        c = self.gp._state()
        kx = self.gp._cross_reduced(x.unsqueeze(0), c)[:, 0, :]  # k x n
        if self.projection == "literal":
            return kx / c.noise.view(-1, 1)
        return kx / (c.kxx + c.noise).view(-1, 1)

    def _project(self, xt: torch.Tensor, yt: torch.Tensor) -> None:
        with torch.no_grad():
            mean, _ = self.gp.predict(xt.unsqueeze(0))
            resid = yt - mean.reshape(self.output_dim)  # k
            g = self.projection_gain(xt)  # k x n
            Y = self.gp.model.train_targets + g * resid.view(-1, 1)  # k x n
            if not bool(torch.isfinite(Y).all()):
                raise NumericalError(
                    f"eq. 9 projection ({self.projection!r}) diverged: targets became non-finite; "
                    "they were left unchanged (use projection='posterior')"
                )
        with self._lock:
            self.gp.set_targets(self._fmt(Y.transpose(0, 1)))
            self.n_projected += 1
            self._version += 1

    # ---------------------------------------------------------- predictions
    def predict(self, x: torch.Tensor, *, include_noise: bool = False):
        """See :meth:`GaussianProcess.predict` (``... x d`` -> ``... x k`` or ``...``)."""
        self._sync()
        return self.gp.predict(x, include_noise=include_noise)

    def expected_mean(self, mu: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        """See :meth:`GaussianProcess.expected_mean`."""
        self._sync()
        return self.gp.expected_mean(mu, var)

    def expected_moments(self, mu: torch.Tensor, var: torch.Tensor):
        """See :meth:`GaussianProcess.expected_moments`."""
        self._sync()
        return self.gp.expected_moments(mu, var)

    def set_targets(self, targets: torch.Tensor) -> None:
        """Replace all support targets (``n x k`` or ``n``), keeping inputs and factors."""
        self._sync()
        with self._lock:
            self.gp.set_targets(targets)
            self._version += 1

    # -------------------------------------------------------- serialisation
    def get_extra_state(self) -> dict[str, object]:
        return {
            "format": 1,
            "inputs": self.gp.train_x.clone(),
            "targets": self.gp.model.train_targets.transpose(0, 1).clone(),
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
        if not isinstance(Y, torch.Tensor) or Y.shape != (X.shape[0], self.output_dim):
            raise InputValidationError("state: support targets of the wrong shape")
        with self._lock:
            self.gp.set_train_data(X.to(self.dtype), self._fmt(Y.to(self.dtype)))
            self.n_added, self.n_projected, self.n_evicted, self.n_trained = (
                int(v) for v in state["counters"]
            )
            self._version += 1

    def extra_repr(self) -> str:
        return (
            f"input_dim={self.input_dim}, output_dim={self.output_dim}, nu={self.nu}, "
            f"capacity={self.capacity}, distance={self.distance!r}, "
            f"projection={self.projection!r}, "
            f"n={len(self)}"
        )
