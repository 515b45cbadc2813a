"""The value guard: keeps the backed-up GP^v targets inside what a value function can be.

The backup ``y <- I_R + gamma W K^-1 y`` (eq. 8) is not a contraction in general: its spectral
radius exceeded 1 in the calibration runs, and the start-state value then grew without bound.
Two checks, both relative to the reward so that they scale with it:

* **Bounds** (``GuardConfig.bounds``): the true value function lies in
  ``[inf r, sup r] / (1 - gamma)``; the backed-up values are projected onto that box (a no-op
  where the backup behaves; for a quadratic reward only the upper bound ``0`` binds).
* **Divergence**: targets that are not finite, or larger in magnitude than
  ``divergence_factor x max |I_R| / (1 - gamma)`` (the largest expected reward seen in any
  backup, discounted), mean the value function is diverging. The sweep is counted, logged as
  ``value/diverged`` and warned about (:class:`~torchgpvi.errors.DivergenceWarning`); finite
  targets are clipped to the bound, non-finite ones are not applied. With
  ``divergence="raise"`` a :class:`~torchgpvi.errors.DivergenceError` is raised instead.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from torchgpvi.config import GuardConfig
from torchgpvi.errors import DivergenceError, DivergenceWarning
from torchgpvi.logging import Logger

__all__ = ["GuardedValues", "ValueGuard"]


@dataclass(frozen=True)
class GuardedValues:
    """What the guard made of one sweep.

    Attributes:
        values: ``m`` targets to apply, or ``None`` if the sweep must not be applied.
        clipped_fraction: fraction of targets clipped by the bounds or the divergence bound
            (1.0 when the sweep is not applied).
    """

    values: torch.Tensor | None
    clipped_fraction: float


class ValueGuard:
    """Checks each sweep's targets (see the module docs).

    Args:
        config: the guard's settings.
        reward_bounds: ``(inf r, sup r)`` of the reward (``-inf`` allowed).
        gamma: the discount.
    """

    def __init__(
        self, config: GuardConfig, reward_bounds: tuple[float, float], gamma: float
    ) -> None:
        self.config = config
        self.gamma = float(gamma)
        lo, hi = reward_bounds
        self.low = lo / (1.0 - self.gamma)
        self.high = hi / (1.0 - self.gamma)
        self.reward_scale = 0.0  # the largest |I_R| seen in any backup
        self.divergences = 0  # sweeps found diverging

    @property
    def divergence_bound(self) -> float:
        """``divergence_factor x max |I_R| / (1 - gamma)`` for the rewards seen so far."""
        return self.config.divergence_factor * max(self.reward_scale, 1e-12) / (1.0 - self.gamma)

    def check(
        self, values: torch.Tensor, expected_reward: torch.Tensor, logger: Logger
    ) -> GuardedValues:
        """Guard one sweep.

        Args:
            values: ``m`` backed-up values ``max_a Q``.
            expected_reward: ``m x p`` the sweep's ``I_R`` terms.
            logger: receives ``value/diverged``.

        Raises:
            DivergenceError: with ``divergence="raise"``, when the sweep diverges.
        """
        frac = 0.0
        if self.config.bounds:
            clipped = (values < self.low) | (values > self.high)
            frac = float(clipped.double().mean())
            values = values.clamp(self.low, self.high)
        ir_max = expected_reward.abs().max()
        v_max = values.abs().max()
        if bool(torch.isfinite(ir_max)):
            self.reward_scale = max(self.reward_scale, float(ir_max))
        bound = self.divergence_bound
        finite = bool(torch.isfinite(values).all())
        if finite and not float(v_max) > bound:
            return GuardedValues(values, frac)
        self._diverged(float(v_max), bound, finite, logger)
        if not finite:
            return GuardedValues(None, 1.0)
        over = values.abs() > bound
        frac = max(frac, float(over.double().mean()))
        return GuardedValues(values.clamp(-bound, bound), frac)

    def _diverged(self, v_max: float, bound: float, finite: bool, logger: Logger) -> None:
        self.divergences += 1
        logger.record("value/diverged", float(self.divergences))
        what = (
            "the targets were clipped to it"
            if finite
            else "the sweep was not applied (non-finite targets)"
        )
        msg = (
            f"value function diverging: a backup gave |V| up to {v_max:.3g}, above "
            f"{bound:.3g} (divergence_factor x max|I_R| / (1 - gamma)); {what} "
            f"({self.divergences} so far). Bound the values (value_bounds), lower gamma or raise "
            "GP^v's noise floor"
        )
        if self.config.divergence == "raise":
            raise DivergenceError(msg)
        warnings.warn(msg, DivergenceWarning, stacklevel=4)

    # ------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, float | int]:
        """Plain data: ``reward_scale`` and ``divergences``."""
        return {"reward_scale": self.reward_scale, "divergences": self.divergences}

    def load_state_dict(self, state: dict[str, float | int]) -> None:
        self.reward_scale = float(state["reward_scale"])
        self.divergences = int(state["divergences"])
