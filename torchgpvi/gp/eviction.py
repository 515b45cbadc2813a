"""Which support point a full set gives up: the leave-one-out removal score.

With ``A = K + sigma_n^2 I`` (per output), ``alpha = A^-1 y`` and ``P = A^-1``, removing point
``i`` from a GP leaves the posterior of the other points. Write ``mu_-i(x_i)`` and
``v_-i = sigma^2_-i(x_i)`` for that posterior's mean and latent variance at ``x_i``,
``r_i = y_i - mu_-i(x_i)`` for the leave-one-out residual and ``s_i = v_-i + sigma_n^2`` for
the leave-one-out predictive variance. The block inverse of ``A`` gives (Rasmussen & Williams
2006, eq. 5.12)

    r_i = alpha_i / P_ii,        s_i = 1 / P_ii,

and, for every input ``x``, the posterior mean without ``i`` differs from the full one by

    m(x) - m_-i(x) = alpha_i k_-i(x, x_i)

(``k_-i`` the posterior covariance given the other points): the mean at ``x_i`` moves by
``alpha_i v_-i = r_i v_-i / s_i``. The score of point ``i`` is

    score_i = sum_k alpha_{k,i}^2 / P_{k,ii} = sum_k r_{k,i}^2 / s_{k,i},

the squared leave-one-out residual in units of the leave-one-out predictive variance, summed
over the outputs (unit-free, so outputs of different scales add up). Equivalently it is the
drop of the data-fit term ``y^T A^-1 y`` when ``i`` is removed, and the squared norm of the
mean change ``alpha_i k~_-i(., x_i)`` in the reproducing-kernel space of the noisy posterior
covariance ``k~_-i = k_-i + sigma_n^2 delta`` (Csato & Opper 2002 score the points of a sparse
online GP this way). A point the others already predict, relative to how sure they are there,
scores low and goes first. The score does not reward coverage: an isolated point whose target
is close to the prior mean (0) also scores low.

``P_ii`` comes from the Cholesky factor, ``P_ii = sum_j (L^-1)_ji^2`` (one batched triangular
inverse, ``O(k n^3 / 3)``), for all outputs and points at once.

**The registry.** Each rule is one class with a ``name`` and ``evict(gp, r)``, registered in
:data:`EVICTIONS` (:func:`register_eviction`); :class:`~torchgpvi.gp.OnlineGP` and the agent's
configuration take any registered name. A new rule is one class and one call.

Shapes: ``k`` outputs, ``n`` support points.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.gp.factor import Factor

if TYPE_CHECKING:
    from torchgpvi.gp.exact import GaussianProcess

__all__ = [
    "EVICTIONS",
    "Eviction",
    "EvictionRule",
    "LeastInformative",
    "Oldest",
    "least_informative",
    "register_eviction",
    "removal_scores",
]

Eviction = str
"""The name of a registered eviction rule (:data:`EVICTIONS`)."""


class EvictionRule(Protocol):
    """Which ``r`` existing points a full support set gives up, and their removal."""

    name: str

    def evict(self, gp: GaussianProcess, r: int) -> None:
        """Remove ``r >= 1`` existing points of ``gp`` (through its change events)."""
        ...


class Oldest:
    """First in, first out: the ``r`` oldest points (recent data matter more for control when
    the dynamics change, Section VI)."""

    name = "oldest"

    def evict(self, gp: GaussianProcess, r: int) -> None:
        gp.drop_first(r)


class LeastInformative:
    """The ``r`` points of smallest leave-one-out score (the module docs), ties towards the
    oldest; one host synchronisation per eviction."""

    name = "informative"

    def evict(self, gp: GaussianProcess, r: int) -> None:
        with torch.no_grad():
            gp.remove_data(least_informative(gp.factor(), r))


EVICTIONS: dict[str, EvictionRule] = {}
"""The eviction rules by name (:func:`register_eviction`)."""


def register_eviction(rule: EvictionRule) -> EvictionRule:
    """Make ``rule`` available by its ``name`` (returned, so it can decorate an instance's
    construction); a name already taken is refused."""
    name = getattr(rule, "name", None)
    if not isinstance(name, str) or not name:
        raise InputValidationError(f"rule: expected a non-empty str name, got {name!r}")
    if name in EVICTIONS:
        raise InputValidationError(f"rule: the eviction {name!r} is already registered")
    if not callable(getattr(rule, "evict", None)):
        raise InputValidationError(f"rule: {name!r} has no evict(gp, r)")
    EVICTIONS[name] = rule
    return rule


register_eviction(Oldest())
register_eviction(LeastInformative())


def removal_scores(factor: Factor) -> torch.Tensor:
    """Per-output scores ``alpha_{k,i}^2 / [(K_k + sigma_n^2 I)^-1]_ii`` (module docs).

    Args:
        factor: the factorisation of ``n >= 1`` points.

    Returns:
        ``k x n``.
    """
    L = factor.L
    eye = torch.eye(L.shape[-1], dtype=L.dtype, device=L.device)
    Linv = torch.linalg.solve_triangular(L, eye, upper=False)  # k x n x n
    p_diag = Linv.square().sum(-2)  # k x n: [A^-1]_ii
    return factor.alpha.square() / p_diag


def least_informative(factor: Factor, r: int) -> torch.Tensor:
    """The ``r`` points with the smallest summed score, ties towards the oldest.

    For ``r > 1`` these are the ``r`` smallest scores of the current set, all computed before
    any removal (no re-scoring in between): scores do not add up, and two points that explain
    each other may both score low although removing both changes the mean more than either.

    Args:
        factor: the factorisation of ``n >= r`` points.
        r: how many to choose (``>= 1``).

    Returns:
        ``r`` positions (``long``, on the factor's device), ascending.
    """
    score = removal_scores(factor).sum(0)  # n
    order = torch.sort(score, stable=True).indices  # equal scores keep their (age) order
    return torch.sort(order[:r]).values
