"""The sections of :class:`~torchgpvi.config.AgentConfig`: frozen dataclasses, each validated
on construction (a bad value is an :class:`~torchgpvi.errors.InputValidationError` naming the
setting by its flat name).

* :class:`ActionConfig`: the action box and how eq. 2 is maximised (grid, gradient refinement).
* :class:`DynamicsConfig` / :class:`ValueConfig` / :class:`RewardConfig`: one support set each
  (Section VI; GP^r only where the agent learns the env's reward).
* :class:`TrainingConfig`: the hyperparameter rounds.
* :class:`LearnerConfig`: the learner process (the real-time pacing).
* :class:`GuardConfig`: the value guard.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError
from torchgpvi.gp.eviction import EVICTIONS

__all__ = [
    "ActionConfig",
    "DynamicsConfig",
    "GuardConfig",
    "LearnerConfig",
    "RewardConfig",
    "SupportSetConfig",
    "TrainingConfig",
    "ValueConfig",
    "as_floats",
    "check_choice",
    "set_frozen",
]


def as_floats(value: object, name: str) -> tuple[float, ...]:
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError) as exc:
        raise InputValidationError(f"{name}: not numeric ({exc})") from exc
    if arr.ndim != 1:
        raise InputValidationError(f"{name}: expected a flat sequence, got shape {arr.shape}")
    return tuple(float(v) for v in arr)


def check_choice(value: object, name: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise InputValidationError(
            f"{name}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        )


def set_frozen(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)  # normalising a frozen dataclass's own field


@dataclass(frozen=True)
class ActionConfig:
    """The action box and the maximisation of eq. 2.

    Attributes:
        low, high: ``da`` bounds of the action (``high > low`` per dimension).
        grid_points: points per action dimension of the grid (``grid_points^da`` actions).
        selection: ``"grid"`` (the grid argmax) or ``"gradient"`` (in ``act``, the argmax moved
            to the vertex of its parabola along each action axis, then refined by projected
            gradient ascent through the differentiable moments; never worse than the grid).
            It pays where the grid is coarse against ``Q``'s curvature (few points per action
            dimension, several action dimensions): on the pendulum with 5 grid points it
            closes most of the gap to a 2,001-point grid, with 41 points there is nothing left
            to gain (``benchmarks/gradient_act.py``, ``docs/data/gradient_act.json``).
        gradient_steps, gradient_lr: Adam steps and step size (a fraction of ``high - low``) of
            that refinement. 3 steps from the vertex fit a 10 Hz tick; each step is a forward
            and a backward pass through the general layers (a few ms).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    grid_points: int = 21
    selection: Literal["grid", "gradient"] = "grid"
    gradient_steps: int = 3
    gradient_lr: float = 0.05

    def __post_init__(self) -> None:
        low, high = as_floats(self.low, "action_low"), as_floats(self.high, "action_high")
        if len(low) != len(high) or not low:
            raise InputValidationError("action_low/action_high: need equal, non-zero lengths")
        for i, (lo, hi) in enumerate(zip(low, high)):
            V.check_in_range(lo, f"action_low[{i}]", -math.inf, math.inf)
            V.check_in_range(hi, f"action_high[{i}]", -math.inf, math.inf)
            if not hi > lo:
                raise InputValidationError(f"action_high[{i}]: must exceed action_low[{i}]={lo}")
        set_frozen(self, "low", low)
        set_frozen(self, "high", high)
        V.check_int(self.grid_points, "n_actions", minimum=2)
        check_choice(self.selection, "action_selection", ("grid", "gradient"))
        V.check_int(self.gradient_steps, "gradient_steps", minimum=1)
        V.check_positive(self.gradient_lr, "gradient_lr")

    @property
    def dim(self) -> int:
        """``da``."""
        return len(self.low)

    def grid(self, **tensor_kw: object) -> torch.Tensor:
        """The ``grid_points^da x da`` action grid (bounds included, ``meshgrid(ij)`` order);
        ``tensor_kw``: ``dtype``, ``device``."""
        axes = [
            torch.linspace(lo, hi, self.grid_points, **tensor_kw)
            for lo, hi in zip(self.low, self.high)
        ]  # type: ignore[arg-type]
        mesh = torch.meshgrid(*axes, indexing="ij")
        return torch.stack([m.reshape(-1) for m in mesh], dim=-1)


@dataclass(frozen=True)
class SupportSetConfig:
    """One online support set (paper Section VI).

    Attributes:
        nu: distance threshold (>= 0): an input farther than ``nu`` from every support point is
            added.
        budget: the most support points (``None``: unbounded, and the cost of a step grows
            with the data); when full, one point is dropped before a new one is added, chosen
            by ``eviction``. Defaults: 150 for GP^d, 250 for GP^v.
        eviction: ``"oldest"`` (first in, first out) or ``"informative"`` (the point whose
            removal changes the posterior mean least; see :class:`~torchgpvi.gp.OnlineGP`).
        noise_floor: lower bound of the GP's noise variance (in the targets' units squared).
        scales: per-input-coordinate distance scales of the criterion (``None``: all 1): an
            input is new when ``||(x - x_i) / scales|| > nu`` for every support point ``x_i``
            (GP^d and GP^r: ``d + da`` scales over ``(s, a)``; GP^v: ``d``). ``from_env`` sets
            the box widths, so ``nu`` is a fraction of every coordinate's range.
    """

    nu: float = 0.5
    budget: int | None = None
    eviction: str = "oldest"
    noise_floor: float = 1e-6
    scales: tuple[float, ...] | None = None

    def _check(self, prefix: str) -> None:
        V.check_nonnegative(self.nu, f"nu_{prefix}")
        if self.scales is not None:
            sc = as_floats(self.scales, f"{prefix}_scales")
            if not all(math.isfinite(v) and v > 0 for v in sc):
                raise InputValidationError(f"{prefix}_scales: expected finite values > 0, got {sc}")
            set_frozen(self, "scales", sc)
        if self.budget is not None:
            V.check_int(self.budget, f"capacity_{prefix}", minimum=1)
        check_choice(self.eviction, f"eviction_{prefix}", tuple(EVICTIONS))
        V.check_positive(self.noise_floor, f"{prefix}_noise_floor")


@dataclass(frozen=True)
class DynamicsConfig(SupportSetConfig):
    """GP^d's support set (by default at most 150 points, the least informative evicted:
    the budget measured on the pendulum, ``docs/performance.md``).

    Attributes:
        projection: what an observation that is not added does (eq. 9): ``"posterior"`` (folded
            into the targets with the stable, posterior-mean gain; see ``docs/gp.md``) or
            ``"none"`` (dropped). The literal gain of the paper diverges and is available only
            on :class:`~torchgpvi.gp.OnlineGP`, where its test documents that.
        constrained: what GP^d does with a transition a state bound decided (``observe(...,
            constrained=True)``, from the env's ``info["constrained"]``: the blimp on the floor,
            whose velocity stays 0 whatever the thrust): ``"include"`` (the paper: learned as
            if it were free dynamics, and eq. 9 spreads it over the model) or ``"exclude"``
            (kept out of GP^d; GP^v's addition and the sweeps go on). ``"include"`` stays the
            default until the blimp experiment's tables are measured with ``"exclude"``.
    """

    budget: int | None = 150
    eviction: str = "informative"
    projection: Literal["posterior", "none"] = "posterior"
    constrained: Literal["include", "exclude"] = "include"

    def __post_init__(self) -> None:
        self._check("dynamics")
        check_choice(self.projection, "projection", ("posterior", "none"))
        check_choice(self.constrained, "dynamics_constrained", ("include", "exclude"))


@dataclass(frozen=True)
class ValueConfig(SupportSetConfig):
    """GP^v's support set (by default at most 250 points, the least informative evicted).

    Attributes:
        preload: support states drawn uniformly in the state box (``AgentConfig.state_low`` /
            ``state_high``) with target 0 before learning starts (the zero prior mean is
            optimistic and drives exploration).
        truncation: the eq. 8 sum over GP^v's periodic images keeps only the images whose
            omission could change a support point's ``E[k]`` by more than ``truncation``
            times GP^v's signal variance (:class:`~torchgpvi.value_iteration.QFunction`;
            ``0``: every image, the full sum).
        form: how ``E[V(s')]`` is read from GP^v's support targets ``y``
            (``docs/algorithm.md``, "A backup that contracts"). ``"averager"``:
            ``(sum_j E[k(s', x_j)] y_j + c mean(y)) / (sum_j E[k(s', x_j)] + c)``, a convex
            combination of the targets, so the backup is a ``gamma``-contraction in the sup
            norm whatever the data, noise or lengthscales (Gordon 1995; Ormoneit & Sen 2002),
            and far from the data ``V`` falls back to the targets' mean instead of the
            optimistic 0; but its bandwidth is GP^v's trained lengthscales, which grew until
            ``V`` went flat on Pendulum-v1 (``docs/data/averager_from_env_probe.json``).
            ``"gp"`` (the default): the GP posterior mean ``E[k(s', X)] K^-1 y`` of the paper
            (eq. 8), whose backup's spectral radius exceeded 1 on both systems.
        prior_weight: ``c`` of the averager in units of GP^v's prior variance ``k(x, x)``: the
            targets' mean weighs as much as ``prior_weight`` support points at the query
            (> 0; it also bounds the averager's modulus below ``gamma`` when it is used alone).
        noise_fraction: with a learned reward (whose range is not known in advance), GP^v's
            noise floor follows the rewards observed: it is raised to ``(noise_fraction x
            (max r - min r))^2`` whenever that grows past ``noise_floor``
            (``from_env``: :data:`torchgpvi.sb3.VALUE_NOISE_FRACTION`); ``None``: the
            fixed ``noise_floor``.
    """

    budget: int | None = 250
    eviction: str = "informative"
    preload: int = 0
    truncation: float = 1e-10
    form: Literal["averager", "gp"] = "gp"
    prior_weight: float = 0.1
    noise_fraction: float | None = None

    def __post_init__(self) -> None:
        self._check("value")
        if self.noise_fraction is not None:
            V.check_positive(self.noise_fraction, "value_noise_fraction")
        check_choice(self.form, "value_form", ("averager", "gp"))
        V.check_positive(self.prior_weight, "value_prior_weight")
        V.check_int(self.preload, "value_points", minimum=0)
        V.check_in_range(self.truncation, "value_truncation", 0.0, 1.0)


@dataclass(frozen=True)
class RewardConfig(SupportSetConfig):
    """GP^r's support set: the env's reward learned from the observed ``(s, a, r)``, where the
    agent is given no closed-form reward (:mod:`torchgpvi.learned_reward`; by default at most
    150 points, the least informative evicted, as GP^d).

    Attributes:
        projection: an observation that is not added is folded into the targets (eq. 9,
            ``"posterior"``: the reward follows a change of the env) or dropped (``"none"``).
        optimism: ``beta`` of an upper confidence bound: the backup reads ``r_hat(s, a) +
            beta sigma_r(s, a)`` with ``sigma_r`` GP^r's posterior standard deviation, so an
            ``(s, a)`` far from GP^r's data looks rewarding (exploration where the env's reward
            gives no gradient, e.g. MountainCarContinuous-v0). Every read uses it: the sweeps,
            ``act`` and ``predict`` alike (a greedy evaluation is then optimistic too; a
            separate mean-value function for exploitation does not exist). 0 (the default):
            the mean.
        lengthscale_fraction: GP^r's lengthscales at most this fraction of ``scales`` (per
            coordinate; ``None``: unbounded). Without a bound the marginal likelihood stretches
            the lengthscale of a coordinate the rewards seen so far do not depend on, and
            ``sigma_r`` stays small there however far the data are.
    """

    nu: float = 0.2
    budget: int | None = 150
    eviction: str = "informative"
    projection: Literal["posterior", "none"] = "posterior"
    optimism: float = 0.0
    lengthscale_fraction: float | None = None

    def __post_init__(self) -> None:
        self._check("reward")
        check_choice(self.projection, "reward_projection", ("posterior", "none"))
        V.check_nonnegative(self.optimism, "reward_optimism")
        if self.lengthscale_fraction is not None:
            V.check_positive(self.lengthscale_fraction, "reward_lengthscale_fraction")
            if self.scales is None:
                raise InputValidationError(
                    "reward_lengthscale_fraction: needs reward_scales (a fraction of what)"
                )


@dataclass(frozen=True)
class TrainingConfig:
    """Hyperparameter rounds: Adam on the exact marginal likelihood, on a private copy.

    Attributes:
        every: transitions between rounds (in the learner process in background mode); with
            ``schedule="doubling"``, the first round's.
        steps: Adam steps per round (L-BFGS iterations with ``optimizer="lbfgs"``).
        lr: Adam learning rate (L-BFGS starts each line search at 1 instead).
        min_points: no round while a support set is smaller.
        value_until: GP^v takes part only in the rounds due at or before this many
            transitions; its hyperparameters stay fixed after (GP^d's rounds go on).
            ``None``: in every round. GP^v's targets are its own backups, so refitting its
            hyperparameters to them feeds the values back into the model that produces them;
            on the pendulum that kept the learned policy wandering long after it was found.
            Fixed too early, it keeps an agent that has not yet learned from learning: at 200
            transitions three of the held-out pendulum seeds 10-19 ended 20 episodes at
            1.85-4.38 x the optimum; the pendulum preset sets 300 (``docs/experiments.md``).
            GPDP's ``train_sweeps`` does the same offline.
        schedule: when rounds fall due (:meth:`due`). ``"every"``: every ``every``
            transitions. ``"doubling"``: as the data grows, at ``every``, ``2 every``,
            ``4 every``... transitions while that is below ``every_max``, then at every
            multiple of ``every_max``; each round warm-starts from the hyperparameters in use.
            ``"dense_first"``: every ``every`` transitions below ``every_max``, then every
            ``every_max``.
            The support sets fill their budgets in the first few hundred transitions, after
            which a round every 10 transitions refits nearly the same data: on Pendulum-v1
            (``from_env`` defaults, 2,000 steps) the rounds were 80 % of the learning time
            (``docs/performance.md``).
        every_max: ``schedule="doubling"``'s longest gap between rounds (one below ``every``
            counts as ``every``).
        optimizer: ``"adam"`` (the design card's) or ``"lbfgs"`` (``torch.optim.LBFGS`` with
            a strong-Wolfe line search on the same objective, a quasi-Newton fit like
            ``botorch.fit_gpytorch_mll``'s; at most ``steps`` iterations, ending early at its
            tolerances; a round runs whole, not in the background learner's slices).
    """

    every: int = 10
    steps: int = 50
    lr: float = 0.05
    min_points: int = 5
    value_until: int | None = None
    schedule: Literal["every", "doubling", "dense_first"] = "every"
    every_max: int = 200
    optimizer: Literal["adam", "lbfgs"] = "adam"

    def __post_init__(self) -> None:
        V.check_int(self.every, "train_every", minimum=1)
        V.check_int(self.steps, "hyper_steps", minimum=1)
        V.check_positive(self.lr, "hyper_lr")
        V.check_int(self.min_points, "min_points", minimum=1)
        if self.value_until is not None:
            V.check_int(self.value_until, "value_train_until", minimum=0)
        check_choice(self.schedule, "train_schedule", ("every", "doubling", "dense_first"))
        V.check_int(self.every_max, "train_every_max", minimum=1)
        check_choice(self.optimizer, "hyper_optimizer", ("adam", "lbfgs"))

    def _gap(self) -> int:
        """The doubling schedule's gap once it stops doubling."""
        return max(self.every, self.every_max)

    def _doubling_points(self, transitions: int) -> list[int]:
        """The due points below ``every_max`` of the growing schedules (``"doubling"``:
        ``every, 2 every, 4 every...``; ``"dense_first"``: every multiple of ``every``), up to
        ``transitions``."""
        out, n = [], self.every
        while n < self._gap() and n <= transitions:
            out.append(n)
            n = 2 * n if self.schedule == "doubling" else n + self.every
        return out

    def due(self, transitions: int) -> bool:
        """Whether a round falls due when the ``transitions``-th transition is learned."""
        return transitions >= 1 and self.due_point(transitions) == transitions

    def rounds_until(self, transitions: int) -> int:
        """How many rounds fell due in the first ``transitions`` transitions (a count that
        grows by one at each due point: the background learner compares it with the rounds it
        started)."""
        if transitions < 1:
            return 0
        if self.schedule == "every":
            return transitions // self.every
        return len(self._doubling_points(transitions)) + transitions // self._gap()

    def due_point(self, transitions: int) -> int:
        """The transition count at which the newest round due after ``transitions``
        transitions fell due (0: none yet)."""
        if self.schedule == "every":
            return transitions - transitions % self.every
        if transitions >= self._gap():
            return transitions - transitions % self._gap()
        points = self._doubling_points(transitions)
        return points[-1] if points else 0

    def trains(self, name: str, due_point: int) -> bool:
        """Whether model ``name`` (``"dynamics"``, ``"value"``) takes part in the round due at
        ``due_point`` transitions."""
        return name != "value" or self.value_until is None or due_point <= self.value_until


@dataclass(frozen=True)
class LearnerConfig:
    """The process learner (:mod:`torchgpvi.learning.process`; used when
    ``AgentConfig.background``).

    Attributes:
        max_sweeps: extra sweeps the learner runs between two transitions when it has the time
            (``None``: as many as the time allows). Default 1: about the two sweeps per
            transition the learner ran when every sweep was an eq. 8 sum; now that repeated
            sweeps reuse the backup's linear map, unlimited ones would run dozens per tick,
            and repeated sweeps of a backup that does not contract diverge
            (``docs/performance.md``).
        threads: torch intra-op threads of the learner process.
        start_timeout: seconds to wait for the learner process to start.
        max_backlog: observed transitions kept until models that learned from them are
            adopted (what a dead learner's successor learns after ``restart_learning()``);
            beyond, the oldest are let go: still learned by a running process, lost (counted
            in ``learner_stats.dropped`` and warned about once) only if none runs. About 0.4
            kB each.
        flush_timeout: seconds ``wait_learning``, ``save`` and ``learn``'s end wait for the
            learner before raising :class:`~torchgpvi.errors.LearnerTimeoutError`.
        heartbeat_timeout: seconds without a heartbeat (beaten every 0.2 s) after which the
            learner process counts as hung (stopped or frozen) and a wait raises at once.
        round_slice: Adam steps of a hyperparameter round between which the learner takes
            the transitions queued meanwhile (``None``: a round runs whole). A round of
            ``training.steps`` takes about 1 s at the pendulum's budgets on a 2-core CPU; run
            whole, every transition arriving during it waited for it.
    """

    max_sweeps: int | None = 1
    threads: int = 1
    start_timeout: float = 60.0
    max_backlog: int = 100_000
    round_slice: int | None = 5
    flush_timeout: float = 120.0
    heartbeat_timeout: float = 5.0

    def __post_init__(self) -> None:
        if self.max_sweeps is not None:
            V.check_int(self.max_sweeps, "max_sweeps", minimum=0)
        V.check_int(self.threads, "learner_threads", minimum=1)
        V.check_positive(self.start_timeout, "start_timeout")
        V.check_int(self.max_backlog, "max_backlog", minimum=1)
        V.check_positive(self.flush_timeout, "flush_timeout")
        V.check_positive(self.heartbeat_timeout, "heartbeat_timeout")
        if self.round_slice is not None:
            V.check_int(self.round_slice, "round_slice", minimum=1)


@dataclass(frozen=True)
class GuardConfig:
    """The value guard: the backup ``y <- I_R + gamma W K^-1 y`` is not a contraction.

    Attributes:
        bounds: project the backed-up values onto ``[inf r, sup r] / (1 - gamma)`` (the box the
            true value function lies in).
        divergence: ``"warn"`` (clip the targets and warn) or ``"raise"`` (a
            :class:`~torchgpvi.errors.DivergenceError`) when a sweep exceeds
            ``divergence_factor x max |I_R| / (1 - gamma)``.
        divergence_factor: >= 1.
    """

    bounds: bool = True
    divergence: Literal["warn", "raise"] = "warn"
    divergence_factor: float = 10.0

    def __post_init__(self) -> None:
        if not isinstance(self.bounds, bool):
            raise InputValidationError(f"value_bounds: expected a bool, got {self.bounds!r}")
        check_choice(self.divergence, "divergence", ("warn", "raise"))
        V.check_in_range(self.divergence_factor, "divergence_factor", 1.0, math.inf)
