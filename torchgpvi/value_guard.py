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
    """What the guard made of one sweep (tensors on the models' device: no host sync).

    Attributes:
        values: ``m`` targets to apply (the previous targets where the sweep was not finite).
        clipped_fraction: 0-dim, the fraction of targets clipped by the bounds or the
            divergence bound (1 when the sweep is not applied).
        diverged: 0-dim bool, whether the sweep diverged.
        finite: 0-dim bool, whether every backed-up value was finite.
        peak: 0-dim, the largest ``|V|`` of the backup (after the bounds, before the clip).
    """

    values: torch.Tensor
    clipped_fraction: torch.Tensor
    diverged: torch.Tensor
    finite: torch.Tensor
    peak: torch.Tensor


class ValueGuard:
    """Checks each sweep's targets (see the module docs).

    The checks are tensor operations on the models' device; the host looks at their outcome
    only in :meth:`report` (once per sweep in the deterministic mode, once per publication in
    the learner), so a sweep itself never waits for the device.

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
        self._scale: torch.Tensor | float = 0.0  # the largest |I_R| seen in any backup
        self._clipped: torch.Tensor | int = 0  # checked sweeps that clipped any target
        self.divergences = 0  # sweeps found diverging (reported)
        self._pending: list[GuardedValues] = []  # checked, not yet looked at by the host

    @property
    def reward_scale(self) -> float:
        """The largest ``|I_R|`` seen in any backup so far."""
        return float(self._scale)

    @reward_scale.setter
    def reward_scale(self, value: float) -> None:
        self._scale = float(value)

    @property
    def clipped_sweeps(self) -> int:
        """Sweeps checked so far (since construction, not checkpointed) in which the bounds
        or the divergence bound clipped at least one target, or which were not applied (one
        host sync). With the averaging read-out (``ValueConfig.form``) the backup stays in
        the bounds by construction, so this stays 0."""
        return int(self._clipped)

    @property
    def divergence_bound(self) -> float:
        """``divergence_factor x max |I_R| / (1 - gamma)`` for the rewards seen so far."""
        return self.config.divergence_factor * max(self.reward_scale, 1e-12) / (1.0 - self.gamma)

    def check(
        self, values: torch.Tensor, expected_reward: torch.Tensor, previous: torch.Tensor
    ) -> GuardedValues:
        """Guard one sweep (no host sync).

        Args:
            values: ``m`` backed-up values ``max_a Q``.
            expected_reward: ``m x p`` the sweep's ``I_R`` terms.
            previous: ``m`` the targets before the sweep (kept if it is not finite).
        """
        frac = values.new_zeros(())
        if self.config.bounds:
            clipped = (values < self.low) | (values > self.high)
            frac = clipped.to(values.dtype).mean()
            values = values.clamp(self.low, self.high)
        ir_max = expected_reward.abs().max()
        scale = torch.as_tensor(self._scale, dtype=values.dtype, device=values.device)
        scale = torch.where(torch.isfinite(ir_max), torch.maximum(scale, ir_max), scale)
        self._scale = scale
        bound = self.config.divergence_factor * scale.clamp_min(1e-12) / (1.0 - self.gamma)
        finite = torch.isfinite(values).all()
        over = values.abs() > bound
        diverged = ~finite | over.any()
        frac = torch.where(
            finite, torch.maximum(frac, over.to(values.dtype).mean()), torch.ones_like(frac)
        )
        out = torch.where(finite, torch.minimum(values.abs(), bound) * values.sign(), previous)
        out = torch.where(over | ~finite, out, values)  # untouched where in bounds: bit-exact
        peak = torch.where(finite, values.abs().max(), torch.full_like(frac, float("inf")))
        self._clipped = self._clipped + (frac > 0).to(torch.int64)
        return GuardedValues(out, frac, diverged, finite, peak)

    def report(self, guarded: GuardedValues, logger: Logger) -> None:
        """Count and report a diverged sweep now (one host sync; the ``"raise"`` mode uses
        this before the targets are applied).

        Raises:
            DivergenceError: with ``divergence="raise"``, when the sweep diverged.
        """
        if bool(guarded.diverged):
            self._diverged(float(guarded.peak), self.divergence_bound, bool(guarded.finite), logger)

    def defer(self, guarded: GuardedValues) -> None:
        """Keep a checked sweep for :meth:`flush` (no host sync)."""
        self._pending.append(guarded)

    def flush(self, logger: Logger) -> None:
        """Count and report the deferred sweeps that diverged (one host sync for all)."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        flags = torch.stack([g.diverged for g in pending]).tolist()
        for g, bad in zip(pending, flags):
            if bad:
                self.report(g, logger)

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
        self._scale = float(state["reward_scale"])
        self.divergences = int(state["divergences"])
