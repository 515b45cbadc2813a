"""The agent's configuration: nested frozen dataclasses, validated once, on construction.

:class:`AgentConfig` is the whole of what :class:`~torchgpvi.OnlineValueIteration` is built from
(besides the reward, the device and the dtype); presets are instances of it, checkpoints store it
as plain data (:meth:`AgentConfig.to_dict` / :meth:`AgentConfig.from_dict`), and scripts build it
from their arguments. Its parts:

* :class:`ActionConfig`: the action box and how eq. 2 is maximised (grid, gradient refinement).
* :class:`DynamicsConfig` / :class:`ValueConfig`: one support set each (Section VI): the distance
  threshold ``nu``, an optional budget, the noise floor; GP^d's eq. 9 projection; GP^v's
  preloaded states.
* :class:`TrainingConfig`: the hyperparameter rounds (Adam on the exact marginal likelihood).
* ``background`` and :class:`LearnerConfig`: learning synchronously in ``observe`` (the
  in-process learner, the default: every loop not bound to the wall clock) or in a background
  process (the real-time pacing).
* :class:`GuardConfig`: the value guard (reward bounds, divergence detection).

The flat keyword names of the published keyword form (``nu_dynamics=0.2``, ``n_actions=41``,
``train_every=10``...) are aliases of nested fields, listed in :data:`FLAT_KEYS`;
:meth:`AgentConfig.replace` takes either spelling (``nu_dynamics=0.2`` or ``dynamics={"nu": 0.2}``
or ``dynamics=DynamicsConfig(nu=0.2)``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from torchgpvi import _validation as V
from torchgpvi.errors import InputValidationError

__all__ = [
    "ActionConfig",
    "AgentConfig",
    "DynamicsConfig",
    "FLAT_KEYS",
    "GuardConfig",
    "LearnerConfig",
    "SupportSetConfig",
    "TrainingConfig",
    "ValueConfig",
    "uniform_states",
]


def _floats(value: object, name: str) -> tuple[float, ...]:
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError) as exc:
        raise InputValidationError(f"{name}: not numeric ({exc})") from exc
    if arr.ndim != 1:
        raise InputValidationError(f"{name}: expected a flat sequence, got shape {arr.shape}")
    return tuple(float(v) for v in arr)


def _choice(value: object, name: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise InputValidationError(
            f"{name}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        )


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)  # normalising a frozen dataclass's own field


@dataclass(frozen=True)
class ActionConfig:
    """The action box and the maximisation of eq. 2.

    Attributes:
        low, high: ``da`` bounds of the action (``high > low`` per dimension).
        grid_points: points per action dimension of the grid (``grid_points^da`` actions).
        selection: ``"grid"`` (the grid argmax) or ``"gradient"`` (the argmax refined in ``act``
            by projected gradient ascent through the differentiable moments).
        gradient_steps, gradient_lr: Adam steps and step size (a fraction of ``high - low``) of
            that refinement.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    grid_points: int = 21
    selection: Literal["grid", "gradient"] = "grid"
    gradient_steps: int = 20
    gradient_lr: float = 0.05

    def __post_init__(self) -> None:
        low, high = _floats(self.low, "action_low"), _floats(self.high, "action_high")
        if len(low) != len(high) or not low:
            raise InputValidationError("action_low/action_high: need equal, non-zero lengths")
        for i, (lo, hi) in enumerate(zip(low, high)):
            V.check_in_range(lo, f"action_low[{i}]", -math.inf, math.inf)
            V.check_in_range(hi, f"action_high[{i}]", -math.inf, math.inf)
            if not hi > lo:
                raise InputValidationError(f"action_high[{i}]: must exceed action_low[{i}]={lo}")
        _set(self, "low", low)
        _set(self, "high", high)
        V.check_int(self.grid_points, "n_actions", minimum=2)
        _choice(self.selection, "action_selection", ("grid", "gradient"))
        V.check_int(self.gradient_steps, "gradient_steps", minimum=1)
        V.check_positive(self.gradient_lr, "gradient_lr")

    @property
    def dim(self) -> int:
        """``da``."""
        return len(self.low)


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
    """

    nu: float = 0.5
    budget: int | None = None
    eviction: Literal["oldest", "informative"] = "oldest"
    noise_floor: float = 1e-6

    def _check(self, prefix: str) -> None:
        V.check_nonnegative(self.nu, f"nu_{prefix}")
        if self.budget is not None:
            V.check_int(self.budget, f"capacity_{prefix}", minimum=1)
        _choice(self.eviction, f"eviction_{prefix}", ("oldest", "informative"))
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
    """

    budget: int | None = 150
    eviction: Literal["oldest", "informative"] = "informative"
    projection: Literal["posterior", "none"] = "posterior"

    def __post_init__(self) -> None:
        self._check("dynamics")
        _choice(self.projection, "projection", ("posterior", "none"))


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
    """

    budget: int | None = 250
    eviction: Literal["oldest", "informative"] = "informative"
    preload: int = 0
    truncation: float = 1e-10
    form: Literal["averager", "gp"] = "gp"
    prior_weight: float = 0.1

    def __post_init__(self) -> None:
        self._check("value")
        _choice(self.form, "value_form", ("averager", "gp"))
        V.check_positive(self.prior_weight, "value_prior_weight")
        V.check_int(self.preload, "value_points", minimum=0)
        V.check_in_range(self.truncation, "value_truncation", 0.0, 1.0)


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
        _choice(self.schedule, "train_schedule", ("every", "doubling", "dense_first"))
        V.check_int(self.every_max, "train_every_max", minimum=1)
        _choice(self.optimizer, "hyper_optimizer", ("adam", "lbfgs"))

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
        _choice(self.divergence, "divergence", ("warn", "raise"))
        V.check_in_range(self.divergence_factor, "divergence_factor", 1.0, math.inf)


_SECTIONS: dict[str, type] = {
    "actions": ActionConfig,
    "dynamics": DynamicsConfig,
    "value": ValueConfig,
    "training": TrainingConfig,
    "learner": LearnerConfig,
    "guard": GuardConfig,
}

FLAT_KEYS: dict[str, tuple[str, str]] = {
    "action_low": ("actions", "low"),
    "action_high": ("actions", "high"),
    "n_actions": ("actions", "grid_points"),
    "action_selection": ("actions", "selection"),
    "gradient_steps": ("actions", "gradient_steps"),
    "gradient_lr": ("actions", "gradient_lr"),
    "nu_dynamics": ("dynamics", "nu"),
    "capacity_dynamics": ("dynamics", "budget"),
    "eviction_dynamics": ("dynamics", "eviction"),
    "dynamics_noise_floor": ("dynamics", "noise_floor"),
    "projection": ("dynamics", "projection"),
    "nu_value": ("value", "nu"),
    "capacity_value": ("value", "budget"),
    "eviction_value": ("value", "eviction"),
    "value_noise_floor": ("value", "noise_floor"),
    "value_points": ("value", "preload"),
    "value_truncation": ("value", "truncation"),
    "value_form": ("value", "form"),
    "value_prior_weight": ("value", "prior_weight"),
    "train_every": ("training", "every"),
    "hyper_steps": ("training", "steps"),
    "hyper_lr": ("training", "lr"),
    "value_train_until": ("training", "value_until"),
    "train_schedule": ("training", "schedule"),
    "train_every_max": ("training", "every_max"),
    "hyper_optimizer": ("training", "optimizer"),
    "max_sweeps": ("learner", "max_sweeps"),
    "max_backlog": ("learner", "max_backlog"),
    "flush_timeout": ("learner", "flush_timeout"),
    "heartbeat_timeout": ("learner", "heartbeat_timeout"),
    "round_slice": ("learner", "round_slice"),
    "value_bounds": ("guard", "bounds"),
    "divergence": ("guard", "divergence"),
    "divergence_factor": ("guard", "divergence_factor"),
}
"""Flat keyword name -> ``(section, field)`` of :class:`AgentConfig`."""


@dataclass(frozen=True)
class AgentConfig:
    """Everything :class:`~torchgpvi.OnlineValueIteration` is built from (validated here).

    Attributes:
        state_dim: ``d``.
        actions: the action box and eq. 2's maximisation.
        periodic: indices of the state's angle coordinates (wrapped into ``[-pi, pi)``).
        state_low, state_high: ``d`` box of the operating region (where GP^v's preloaded states
            are drawn; required when ``value.preload > 0``).
        gamma: discount in ``[0, 1)``.
        epsilon: exploration probability (a uniform random action).
        sweeps: eq. 8 backups of all GP^v targets per observed transition.
        dynamics, value: the two support sets.
        training: hyperparameter rounds.
        background: learn in a background process (the process learner,
            :mod:`torchgpvi.learning.process`): ``act`` answers from the latest published
            models, ``observe`` sends and returns; the pacing of a loop on the wall clock
            (``run_realtime``, ``--realtime HZ``). ``False`` (the default): the in-process
            learner, the same work synchronously in ``observe``, every transition learned and
            the run reproducible: the pacing of every loop not bound to the wall clock
            (``learn``, ``rollout``, a hand loop on a simulator).
        learner: the process learner's settings.
        guard: the value guard.
        threads: torch intra-op threads the agent's own calls run at (``act``, ``predict``,
            ``observe``, ``sweep``, ``learn``; the caller's setting is restored after each). The
            models are small (a few hundred support points at most), where a second thread
            costs more in synchronisation than it gains, and far more when the cores are busy:
            ``learn`` on Pendulum-v1 took 4.3 x longer at torch's default of 2 threads than at
            1 on this 2-core machine with other work running (``benchmarks/threads.py``,
            ``docs/data/threads.json``). ``None``: the caller's setting (with a learner process
            running, ``act`` and ``predict`` still run at one thread).
        seed: seeds the agent's generator and the preloaded states.
    """

    state_dim: int
    actions: ActionConfig
    periodic: tuple[int, ...] = ()
    state_low: tuple[float, ...] | None = None
    state_high: tuple[float, ...] | None = None
    gamma: float = 0.99
    epsilon: float = 0.1
    sweeps: int = 1
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    value: ValueConfig = field(default_factory=ValueConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    background: bool = False
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    threads: int | None = 1
    seed: int = 0

    def __post_init__(self) -> None:
        d = V.check_int(self.state_dim, "state_dim", minimum=1)
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise InputValidationError(
                    f"{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}"
                )
        periodic = tuple(V.check_int(p, "periodic", minimum=0) for p in self.periodic)
        for p in periodic:
            if p >= d:
                raise InputValidationError(f"periodic: index {p} out of range for state_dim {d}")
        if len(set(periodic)) != len(periodic):
            raise InputValidationError(f"periodic: repeated index in {periodic}")
        _set(self, "periodic", periodic)
        if self.threads is not None:
            V.check_int(self.threads, "threads", minimum=1)
        if (self.state_low is None) != (self.state_high is None):
            raise InputValidationError("state_low/state_high: give both or neither")
        if self.state_low is not None:
            low, high = _floats(self.state_low, "state_low"), _floats(self.state_high, "state_high")
            if len(low) != d or len(high) != d:
                raise InputValidationError(f"state_low/state_high: expected {d} values each")
            for i, (lo, hi) in enumerate(zip(low, high)):
                V.check_in_range(lo, f"state_low[{i}]", -math.inf, math.inf)
                V.check_in_range(hi, f"state_high[{i}]", -math.inf, math.inf)
                if not hi > lo:
                    raise InputValidationError(f"state_high[{i}]: must exceed state_low[{i}]")
            _set(self, "state_low", low)
            _set(self, "state_high", high)
        elif self.value.preload > 0:
            raise InputValidationError(
                "value_points: preloaded states need the state box (state_low/state_high)"
            )
        V.check_in_range(self.gamma, "gamma", 0.0, 1.0, high_inclusive=False)
        V.check_in_range(self.epsilon, "epsilon", 0.0, 1.0)
        V.check_int(self.sweeps, "sweeps", minimum=0)
        if not isinstance(self.background, bool):
            raise InputValidationError(f"background: expected a bool, got {self.background!r}")
        V.check_int(self.seed, "seed", minimum=0)

    @property
    def action_dim(self) -> int:
        """``da``."""
        return self.actions.dim

    # ------------------------------------------------------------ building
    @classmethod
    def create(
        cls,
        *,
        state_dim: int,
        action_low: Sequence[float] | float,
        action_high: Sequence[float] | float,
        **settings: Any,
    ) -> AgentConfig:
        """The keyword form: ``state_dim``, the action bounds and any setting of
        :meth:`replace` (flat aliases or sections).

        Raises:
            InputValidationError: naming the bad or unknown setting.
        """
        base = cls(
            state_dim=state_dim,
            actions=ActionConfig(
                _floats(action_low, "action_low"), _floats(action_high, "action_high")
            ),
        )
        return base.replace(**settings) if settings else base

    def replace(self, **settings: Any) -> AgentConfig:
        """A copy with some settings changed, validated.

        Args:
            **settings: top-level fields (``gamma=0.99``), flat aliases from :data:`FLAT_KEYS`
                (``nu_dynamics=0.2``), or whole sections as a config object or a mapping of its
                fields (``dynamics={"nu": 0.2}``).

        Raises:
            InputValidationError: naming an unknown key or a bad value.
        """
        top = {f.name for f in dataclasses.fields(self)}
        sections: dict[str, dict[str, Any]] = {name: {} for name in _SECTIONS}
        whole: dict[str, Any] = {}
        plain: dict[str, Any] = {}
        for key, value in settings.items():
            if key in FLAT_KEYS:
                sec, fld = FLAT_KEYS[key]
                sections[sec][fld] = value
            elif key in _SECTIONS:
                if isinstance(value, _SECTIONS[key]):
                    whole[key] = value
                elif isinstance(value, Mapping):
                    sections[key].update(value)
                else:
                    raise InputValidationError(
                        f"{key}: expected a {_SECTIONS[key].__name__} or a mapping, "
                        f"got {type(value).__name__}"
                    )
            elif key in top:
                plain[key] = value
            else:
                raise InputValidationError(
                    f"settings: unknown agent setting {key!r} (known: "
                    f"{', '.join(sorted(top | set(FLAT_KEYS)))})"
                )
        for name, cls in _SECTIONS.items():
            base = whole.get(name, getattr(self, name))
            if sections[name]:
                known = {f.name for f in dataclasses.fields(cls)}
                bad = set(sections[name]) - known
                if bad:
                    raise InputValidationError(
                        f"{name}: unknown fields {sorted(bad)} (known: {sorted(known)})"
                    )
                base = dataclasses.replace(base, **sections[name])
            plain[name] = base
        return dataclasses.replace(self, **plain)

    # ---------------------------------------------------------- plain data
    def to_dict(self) -> dict[str, Any]:
        """Plain nested data (lists, numbers, strings, ``None``): for checkpoints and JSON."""

        def plain(v: Any) -> Any:
            return list(v) if isinstance(v, tuple) else v

        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if dataclasses.is_dataclass(v):
                out[f.name] = {g.name: plain(getattr(v, g.name)) for g in dataclasses.fields(v)}
            else:
                out[f.name] = plain(v)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AgentConfig:
        """Inverse of :meth:`to_dict`.

        Raises:
            InputValidationError: naming a missing, unknown or bad field.
        """
        if not isinstance(data, Mapping):
            raise InputValidationError(f"data: expected a mapping, got {type(data).__name__}")
        data = _without_removed(data)
        known = {f.name for f in dataclasses.fields(cls)}
        bad = set(data) - known
        if bad:
            raise InputValidationError(f"data: unknown fields {sorted(bad)}")
        for key in ("state_dim", "actions"):
            if key not in data:
                raise InputValidationError(f"data: missing field {key!r}")
        kw: dict[str, Any] = {}
        for key, value in data.items():
            if key in _SECTIONS:
                if not isinstance(value, Mapping):
                    raise InputValidationError(f"{key}: expected a mapping")
                fields = {f.name for f in dataclasses.fields(_SECTIONS[key])}
                if set(value) - fields:
                    raise InputValidationError(
                        f"{key}: unknown fields {sorted(set(value) - fields)}"
                    )
                kw[key] = _SECTIONS[key](**value)
            elif key in ("periodic", "state_low", "state_high") and value is not None:
                kw[key] = tuple(value)
            else:
                kw[key] = value
        return cls(**kw)

    # --------------------------------------------------------- preloading
    def initial_value_states(self) -> np.ndarray | None:
        """GP^v's preloaded support states (``value.preload x d``), or ``None`` for none.

        Drawn by :func:`uniform_states` from ``numpy.random.default_rng(seed)``.
        """
        n = self.value.preload
        if n == 0:
            return None
        assert self.state_low is not None and self.state_high is not None
        return uniform_states(n, self.state_low, self.state_high, np.random.default_rng(self.seed))


REMOVED_SETTINGS: dict[tuple[str | None, str], object] = {
    ("actions", "backup"): "grid",
    ("actions", "coarse_points"): 5,
    ("value", "cutoff"): 0.0,
    (None, "exploration_bonus"): 0.0,
    (None, "sweep_tolerance"): 0.0,
    (None, "sweep_limit"): 100,
    (None, "sweep_guard"): True,
}
"""Settings deleted because their own measurements showed they lose (``docs/history.md``):
``(section or None, field)`` -> the value every earlier default had. A saved configuration that
holds one at that value loads without it; at any other value it is refused by name."""


def _without_removed(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` (:meth:`AgentConfig.to_dict`'s form) without the :data:`REMOVED_SETTINGS` at
    their old defaults; one at another value raises naming it."""
    out = dict(data)
    for (section, name), default in REMOVED_SETTINGS.items():
        holder = out if section is None else out.get(section)
        if not isinstance(holder, Mapping) or name not in holder:
            continue
        where = name if section is None else f"{section}.{name}"
        if holder[name] != default:
            raise InputValidationError(
                f"{where}: this setting was removed (its measurements lost, docs/history.md); "
                f"only its old default {default!r} loads, got {holder[name]!r}"
            )
        if section is None:
            del out[name]
        else:
            out[section] = {k: v for k, v in holder.items() if k != name}
    return out


def uniform_states(
    n: int, low: Sequence[float], high: Sequence[float], rng: np.random.Generator
) -> np.ndarray:
    """``n x d`` states uniform in the box ``[low, high]``, drawn coordinate by coordinate.

    Args:
        n: number of states (>= 1).
        low, high: ``d`` bounds (``high > low``).
        rng: the generator (``n`` draws for coordinate 0, then ``n`` for coordinate 1, ...).
    """
    n = V.check_int(n, "n", minimum=1)
    lo, hi = _floats(low, "low"), _floats(high, "high")
    if len(lo) != len(hi) or any(not b > a for a, b in zip(lo, hi)):
        raise InputValidationError(
            f"low/high: expected equal lengths and high > low, got {lo}, {hi}"
        )
    return np.stack([rng.uniform(a, b, n) for a, b in zip(lo, hi)], axis=-1)
