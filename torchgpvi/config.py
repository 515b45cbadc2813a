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
from typing import Any

import numpy as np

from torchgpvi import _validation as V
from torchgpvi.config_sections import (
    ActionConfig,
    DynamicsConfig,
    GuardConfig,
    LearnerConfig,
    RewardConfig,
    SupportSetConfig,
    TrainingConfig,
    ValueConfig,
    as_floats,
    set_frozen,
)
from torchgpvi.errors import InputValidationError

__all__ = [
    "ActionConfig",
    "AgentConfig",
    "DynamicsConfig",
    "FLAT_KEYS",
    "GuardConfig",
    "LearnerConfig",
    "RewardConfig",
    "SupportSetConfig",
    "TrainingConfig",
    "ValueConfig",
    "uniform_states",
]


_SECTIONS: dict[str, type] = {
    "actions": ActionConfig,
    "dynamics": DynamicsConfig,
    "value": ValueConfig,
    "reward_model": RewardConfig,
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
    "dynamics_constrained": ("dynamics", "constrained"),
    "dynamics_scales": ("dynamics", "scales"),
    "nu_value": ("value", "nu"),
    "capacity_value": ("value", "budget"),
    "eviction_value": ("value", "eviction"),
    "value_noise_floor": ("value", "noise_floor"),
    "value_points": ("value", "preload"),
    "value_truncation": ("value", "truncation"),
    "value_form": ("value", "form"),
    "value_prior_weight": ("value", "prior_weight"),
    "value_scales": ("value", "scales"),
    "value_noise_fraction": ("value", "noise_fraction"),
    "nu_reward": ("reward_model", "nu"),
    "capacity_reward": ("reward_model", "budget"),
    "eviction_reward": ("reward_model", "eviction"),
    "reward_noise_floor": ("reward_model", "noise_floor"),
    "reward_scales": ("reward_model", "scales"),
    "reward_projection": ("reward_model", "projection"),
    "reward_optimism": ("reward_model", "optimism"),
    "reward_lengthscale_fraction": ("reward_model", "lengthscale_fraction"),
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
        reward_model: GP^r's support set (used only where the agent learns the env's reward:
            no closed-form reward given).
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
    reward_model: RewardConfig = field(default_factory=RewardConfig)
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
        set_frozen(self, "periodic", periodic)
        da = self.actions.dim
        for name, n in (("dynamics", d + da), ("value", d), ("reward", d + da)):
            sc = getattr(self, "reward_model" if name == "reward" else name).scales
            if sc is not None and len(sc) != n:
                raise InputValidationError(
                    f"{name}_scales: expected {n} scales (one per input coordinate), got {len(sc)}"
                )
        if self.threads is not None:
            V.check_int(self.threads, "threads", minimum=1)
        if (self.state_low is None) != (self.state_high is None):
            raise InputValidationError("state_low/state_high: give both or neither")
        if self.state_low is not None:
            low, high = (
                as_floats(self.state_low, "state_low"),
                as_floats(self.state_high, "state_high"),
            )
            if len(low) != d or len(high) != d:
                raise InputValidationError(f"state_low/state_high: expected {d} values each")
            for i, (lo, hi) in enumerate(zip(low, high)):
                V.check_in_range(lo, f"state_low[{i}]", -math.inf, math.inf)
                V.check_in_range(hi, f"state_high[{i}]", -math.inf, math.inf)
                if not hi > lo:
                    raise InputValidationError(f"state_high[{i}]: must exceed state_low[{i}]")
            set_frozen(self, "state_low", low)
            set_frozen(self, "state_high", high)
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
                as_floats(action_low, "action_low"), as_floats(action_high, "action_high")
            ),
        )
        return base.replace(**settings) if settings else base

    @classmethod
    def from_arguments(
        cls,
        config: AgentConfig | None,
        state_dim: int | None,
        action_low: Sequence[float] | float | None,
        action_high: Sequence[float] | float | None,
        periodic: Sequence[int] | None,
        seed: int | None,
        settings: Mapping[str, Any],
    ) -> AgentConfig:
        """The configuration an agent's constructor arguments describe: ``config`` with the
        other arguments applied, or the keyword form (:meth:`create`) without one.

        Raises:
            InputValidationError: naming a missing, conflicting or bad argument.
        """
        top = {"periodic": periodic, "seed": seed}
        extra = {k: v for k, v in top.items() if v is not None}
        if config is None:
            if state_dim is None or action_low is None or action_high is None:
                raise InputValidationError(
                    "config: give an AgentConfig, or state_dim, action_low and action_high"
                )
            return cls.create(
                state_dim=state_dim,
                action_low=action_low,
                action_high=action_high,
                **extra,
                **settings,
            )
        if not isinstance(config, cls):
            raise InputValidationError(
                f"config: expected an AgentConfig, got {type(config).__name__}"
            )
        if state_dim is not None or action_low is not None or action_high is not None:
            raise InputValidationError(
                "state_dim/action_low/action_high: already in config; change them with "
                "config.replace(...)"
            )
        return config.replace(**extra, **settings) if extra or settings else config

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
    lo, hi = as_floats(low, "low"), as_floats(high, "high")
    if len(lo) != len(hi) or any(not b > a for a, b in zip(lo, hi)):
        raise InputValidationError(
            f"low/high: expected equal lengths and high > low, got {lo}, {hi}"
        )
    return np.stack([rng.uniform(a, b, n) for a, b in zip(lo, hi)], axis=-1)
