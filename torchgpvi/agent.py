"""Algorithm 1 of the paper: online value iteration with GP dynamics and GP value models.

:class:`OnlineValueIteration` owns its models (GP^d, GP^v), their hyperparameter trainers, its
action grid and its random generator. Per transition ``(s_t, a_t, s_{t+1})``, :meth:`observe`
runs lines 3-14 of Algorithm 1:

* GP^d (one output per state coordinate, inputs ``(s, a)``, targets the state *change*,
  angles wrapped) adds the transition if it is farther than ``nu_dynamics`` from its support set,
  otherwise projects it onto the targets (eq. 9, the stable form);
* GP^v adds ``s_t`` if it is farther than ``nu_value`` from its support states, with the initial
  target ``R(s_{t+1}) + gamma V(s_{t+1})`` (line 11);
* all GP^v targets are backed up by eq. 8 over the action grid (``sweeps`` times);
* hyperparameters are trained synchronously every ``train_every`` steps (deterministic mode) or
  continuously in background threads.

Predicting the *change* of the state rather than the next state keeps the GP's prior (zero mean)
at "nothing moves", which is far better than a zero next state for a system that moves little
per step (the calibration experiment found differences far better than absolute targets).

Values are projected onto ``[min I_R / (1 - gamma), sup r / (1 - gamma)]`` after each sweep: the
backup ``y <- I_R + gamma W K^-1 y`` is not a contraction in general (its spectral radius, see
:meth:`OnlineValueIteration.backup_spectral_radius`, exceeded 1 in the calibration runs), and
the true value function lies in that box, so the projection costs nothing where the backup is
well behaved and stops divergence where it is not. Both bounds come from the reward itself, so
they scale with it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi.errors import (
    CheckpointError,
    DivergenceError,
    DivergenceWarning,
    InputValidationError,
    TorchGPVIWarning,
    TrainerError,
)
from torchgpvi.gp import moments
from torchgpvi.gp.online import OnlineGP
from torchgpvi.gp.trainer import HyperparameterTrainer
from torchgpvi.logging import Logger, NullLogger
from torchgpvi.rewards import QuadraticReward, Reward, SaturatingReward
from torchgpvi.utils import wrap_periodic
from torchgpvi.value_iteration import BackupResult, NextStateModel, QFunction, refine_actions

__all__ = ["AgentConfig", "OnlineValueIteration"]

CHECKPOINT_FORMAT = "torchgpvi.OnlineValueIteration"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class AgentConfig:
    """Settings of :class:`OnlineValueIteration` (validated; see the class for their meaning)."""

    state_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    periodic: tuple[int, ...] = ()
    gamma: float = 0.99
    nu_dynamics: float = 0.5
    nu_value: float = 0.5
    n_actions: int = 21
    epsilon: float = 0.1
    action_selection: Literal["grid", "gradient"] = "grid"
    sweeps: int = 1
    capacity_dynamics: int | None = None
    capacity_value: int | None = None
    background: bool = False
    train_every: int = 10
    hyper_steps: int = 50
    hyper_lr: float = 0.05
    gradient_steps: int = 20
    gradient_lr: float = 0.05
    value_bounds: Literal["upper", "both", "none"] = "upper"
    bound_expected_value: bool = False
    dynamics_noise_floor: float = 1e-6
    value_noise_floor: float = 1e-6
    value_noise_ratio: float = 0.0
    variance_scale: float = 1.0
    dynamics_projection: Literal["posterior", "literal", "none"] = "posterior"
    divergence: Literal["warn", "raise"] = "warn"
    divergence_factor: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        V.check_int(self.state_dim, "state_dim", minimum=1)
        if len(self.action_low) != len(self.action_high) or not self.action_low:
            raise InputValidationError("action_low/action_high: need equal, non-zero lengths")
        for i, (lo, hi) in enumerate(zip(self.action_low, self.action_high)):
            V.check_in_range(lo, f"action_low[{i}]", -math.inf, math.inf)
            if not hi > lo:
                raise InputValidationError(f"action_high[{i}]: must exceed action_low[{i}]={lo}")
        for p in self.periodic:
            if not 0 <= p < self.state_dim:
                raise InputValidationError(f"periodic: index {p} out of range for state_dim")
        V.check_in_range(self.gamma, "gamma", 0.0, 1.0, high_inclusive=False)
        V.check_nonnegative(self.nu_dynamics, "nu_dynamics")
        V.check_nonnegative(self.nu_value, "nu_value")
        V.check_int(self.n_actions, "n_actions", minimum=2)
        V.check_in_range(self.epsilon, "epsilon", 0.0, 1.0)
        if self.action_selection not in ("grid", "gradient"):
            raise InputValidationError(
                f"action_selection: expected 'grid' or 'gradient', got {self.action_selection!r}"
            )
        V.check_int(self.sweeps, "sweeps", minimum=0)
        if self.value_bounds not in ("upper", "both", "none"):
            raise InputValidationError(
                f"value_bounds: expected 'upper', 'both' or 'none', got {self.value_bounds!r}"
            )
        for name in ("capacity_dynamics", "capacity_value"):
            if getattr(self, name) is not None:
                V.check_int(getattr(self, name), name, minimum=1)
        V.check_int(self.train_every, "train_every", minimum=1)
        V.check_int(self.hyper_steps, "hyper_steps", minimum=1)
        V.check_positive(self.hyper_lr, "hyper_lr")
        V.check_int(self.gradient_steps, "gradient_steps", minimum=1)
        V.check_positive(self.gradient_lr, "gradient_lr")
        V.check_positive(self.dynamics_noise_floor, "dynamics_noise_floor")
        V.check_positive(self.value_noise_floor, "value_noise_floor")
        V.check_in_range(self.value_noise_ratio, "value_noise_ratio", 0.0, 1.0)
        V.check_nonnegative(self.variance_scale, "variance_scale")
        if self.dynamics_projection not in ("posterior", "literal", "none"):
            raise InputValidationError(
                "dynamics_projection: expected 'posterior', 'literal' or 'none', "
                f"got {self.dynamics_projection!r}"
            )
        if self.divergence not in ("warn", "raise"):
            raise InputValidationError(
                f"divergence: expected 'warn' or 'raise', got {self.divergence!r}"
            )
        V.check_in_range(self.divergence_factor, "divergence_factor", 1.0, math.inf)
        V.check_int(self.seed, "seed", minimum=0)

    @property
    def action_dim(self) -> int:
        return len(self.action_low)


@dataclass
class StepInfo:
    """What :meth:`OnlineValueIteration.observe` did (for logging and tests)."""

    added_dynamics: bool
    added_value: bool
    clipped_fraction: float
    timings_ms: dict[str, float] = field(default_factory=dict)


def _to_cpu(obj: Any) -> Any:
    """Tensors in nested dicts/lists moved to the CPU (checkpoints are device-neutral)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


class OnlineValueIteration(nn.Module):
    """The paper's agent (Algorithm 1) with epsilon-greedy exploration.

    Args:
        state_dim: ``d``.
        action_low, action_high: ``da`` action bounds.
        reward: the reward of the next state, with a closed-form ``expected`` (eq. 7's I_R).
        periodic: indices of angle coordinates of the state (wrapped into ``[-pi, pi)``).
        gamma: discount in ``[0, 1)``.
        nu_dynamics, nu_value: distance thresholds of the support sets (Section VI).
        n_actions: grid points per action dimension (eq. 2's maximisation).
        epsilon: exploration probability (uniform random action).
        action_selection: ``"grid"`` or ``"gradient"`` (grid argmax refined by projected
            gradient ascent through the differentiable moments).
        value_points: optional ``m x d`` support states preloaded into GP^v (targets 0: the
            zero prior mean is optimistic and drives exploration).
        seed: seed of the agent's own generator (exploration).
        device, dtype: of all models (float64 by default).
        logger: a :class:`~torchgpvi.logging.Logger` (default: none).
        **settings: further :class:`AgentConfig` fields (``sweeps``, ``capacity_dynamics``,
            ``background``, ``train_every``, ...).

    ``act`` and ``observe`` take and return numpy arrays (the environment boundary); everything
    inside is torch on ``device``.
    """

    def __init__(
        self,
        state_dim: int,
        action_low: Sequence[float],
        action_high: Sequence[float],
        reward: Reward,
        *,
        periodic: Sequence[int] = (),
        gamma: float = 0.99,
        nu_dynamics: float = 0.5,
        nu_value: float = 0.5,
        n_actions: int = 21,
        epsilon: float = 0.1,
        action_selection: Literal["grid", "gradient"] = "grid",
        value_points: object | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        logger: Logger | None = None,
        **settings: Any,
    ) -> None:
        super().__init__()
        try:
            low = tuple(float(v) for v in np.atleast_1d(np.asarray(action_low, dtype=float)))
            high = tuple(float(v) for v in np.atleast_1d(np.asarray(action_high, dtype=float)))
        except (TypeError, ValueError) as exc:
            raise InputValidationError(f"action_low/action_high: not numeric ({exc})") from exc
        unknown = set(settings) - {f.name for f in dataclasses.fields(AgentConfig)}
        if unknown:
            raise InputValidationError(f"settings: unknown agent settings {sorted(unknown)}")
        self.config = AgentConfig(
            state_dim=state_dim,
            action_low=low,
            action_high=high,
            periodic=tuple(int(p) for p in periodic),
            gamma=gamma,
            nu_dynamics=nu_dynamics,
            nu_value=nu_value,
            n_actions=n_actions,
            epsilon=epsilon,
            action_selection=action_selection,
            seed=seed,
            **settings,
        )
        if not isinstance(reward, Reward):
            raise InputValidationError(
                f"reward: expected a torchgpvi Reward, got {type(reward).__name__}"
            )
        if reward.dim != state_dim:
            raise InputValidationError(f"reward: dimension {reward.dim} != state_dim {state_dim}")
        if dtype not in (torch.float32, torch.float64):
            raise InputValidationError(f"dtype: expected float32 or float64, got {dtype}")
        self._device = torch.device(device)
        self._dtype = dtype
        cfg = self.config
        d, da = cfg.state_dim, cfg.action_dim
        kw = {"dtype": dtype, "device": self._device}
        self.reward = reward.to(**kw)
        self.register_buffer("action_low", torch.tensor(low, **kw))
        self.register_buffer("action_high", torch.tensor(high, **kw))
        self.register_buffer("action_grid", self._make_grid())
        self.dynamics = OnlineGP(
            d + da,
            d,
            nu=cfg.nu_dynamics,
            capacity=cfg.capacity_dynamics,
            projection=cfg.dynamics_projection,
            periodic=cfg.periodic,
            noise_floor=cfg.dynamics_noise_floor,
            **kw,
        )
        self.value = OnlineGP(
            d,
            1,
            nu=cfg.nu_value,
            capacity=cfg.capacity_value,
            projection="none",
            periodic=cfg.periodic,
            noise_floor=cfg.value_noise_floor,
            **kw,
        )
        self.next_state = NextStateModel(
            self.dynamics, cfg.periodic, variance_scale=cfg.variance_scale
        )
        self.q_function = QFunction(self.next_state, self.value, self.reward, cfg.gamma)
        self.trainers = {
            name: HyperparameterTrainer(
                gp, steps=cfg.hyper_steps, lr=cfg.hyper_lr, min_points=5, min_noise_ratio=ratio
            )
            for name, gp, ratio in (
                ("dynamics", self.dynamics, 0.0),
                ("value", self.value, cfg.value_noise_ratio),
            )
        }
        self.generator = torch.Generator(device=self._device)
        self.generator.manual_seed(cfg.seed)
        self.logger: Logger = logger if logger is not None else NullLogger()
        self.num_steps = 0
        self.trainer_errors: list[BaseException] = []
        self.last_backup: BackupResult | None = None
        self._value_low = math.inf
        self._reward_scale = 0.0  # largest |I_R| seen in any backup
        self.divergences = 0  # sweeps rejected as diverging
        if value_points is not None:
            pts = V.as_tensor(value_points, "value_points", ndim=2, last_dim=d, **kw)
            self.value.add(pts, torch.zeros(pts.shape[0], **kw))

    # ------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    def _make_grid(self) -> torch.Tensor:
        cfg = self.config
        axes = [
            torch.linspace(lo, hi, cfg.n_actions, dtype=self._dtype, device=self._device)
            for lo, hi in zip(cfg.action_low, cfg.action_high)
        ]
        mesh = torch.meshgrid(*axes, indexing="ij")
        return torch.stack([m.reshape(-1) for m in mesh], dim=-1)  # p x da

    def _state(self, s: object, name: str) -> torch.Tensor:
        t = V.as_tensor(s, name, dtype=self._dtype, device=self._device)
        if t.shape != (self.config.state_dim,):
            raise InputValidationError(
                f"{name}: expected shape ({self.config.state_dim},), got {tuple(t.shape)}"
            )
        return wrap_periodic(t, self.config.periodic)

    def _action(self, a: object, name: str = "action") -> torch.Tensor:
        t = V.as_tensor(a, name, dtype=self._dtype, device=self._device)
        if t.ndim == 0 and self.config.action_dim == 1:
            t = t.reshape(1)
        if t.shape != (self.config.action_dim,):
            raise InputValidationError(
                f"{name}: expected shape ({self.config.action_dim},), got {tuple(t.shape)}"
            )
        tol = 1e-9 * (self.action_high - self.action_low)
        if bool(((t < self.action_low - tol) | (t > self.action_high + tol)).any()):
            raise InputValidationError(
                f"{name}: {t.tolist()} outside the bounds "
                f"[{self.config.action_low}, {self.config.action_high}]"
            )
        return t.clamp(self.action_low, self.action_high)

    def state_change(self, state: object, next_state: object) -> torch.Tensor:
        """The GP^d target for a transition: ``s' - s`` with angle coordinates wrapped (``d``)."""
        return self._change(self._state(state, "state"), self._state(next_state, "next_state"))

    def _change(self, s: torch.Tensor, s1: torch.Tensor) -> torch.Tensor:
        return wrap_periodic(s1 - s, self.config.periodic)

    # ---------------------------------------------------------------- act
    def greedy_action(self, state: torch.Tensor) -> torch.Tensor:
        """eq. 2 for one state (``d``) -> ``da`` (grid argmax, optionally refined by gradient)."""
        with torch.no_grad():
            q, _ = self.q_function(state.unsqueeze(0), self.action_grid)  # p
            a = self.action_grid[q.argmax()]
        if self.config.action_selection == "gradient":
            a, _ = refine_actions(
                self.q_function,
                state.unsqueeze(0),
                a.unsqueeze(0),
                self.action_low,
                self.action_high,
                steps=self.config.gradient_steps,
                lr=self.config.gradient_lr,
            )
            a = a[0]
        return a

    def act(self, state: object, explore: bool = True) -> np.ndarray:
        """Choose an action for ``state`` (``d``): epsilon-greedy if ``explore``, else greedy.

        Returns:
            ``da`` numpy array within the action bounds.
        """
        s = self._state(state, "state")
        self._poll_trainers()
        if explore and self.config.epsilon > 0:
            u = torch.rand(1, generator=self.generator, device=self._device, dtype=self._dtype)
            r = torch.rand(
                self.config.action_dim,
                generator=self.generator,
                device=self._device,
                dtype=self._dtype,
            )
            if bool(u < self.config.epsilon):
                a = self.action_low + r * (self.action_high - self.action_low)
                return a.cpu().numpy()
        return self.greedy_action(s).detach().cpu().numpy()

    # ------------------------------------------------------------ observe
    def observe(self, state: object, action: object, next_state: object) -> StepInfo:
        """Lines 3-14 of Algorithm 1 for one transition.

        Args:
            state: ``d`` state ``s_t``; action: ``da`` action ``a_t`` (within the bounds);
            next_state: ``d`` observed ``s_{t+1}``.

        Raises:
            InputValidationError: naming the bad argument; the agent is unchanged then.
        """
        s = self._state(state, "state")
        a = self._action(action)
        s1 = self._state(next_state, "next_state")
        self._poll_trainers()
        cfg = self.config
        t = {"start": time.perf_counter()}
        # GP^d: add or project (lines 3-8); the target is the wrapped state change
        delta = self._change(s, s1)
        added_d = self.dynamics.observe(torch.cat([s, a]), delta)
        t["dynamics"] = time.perf_counter()
        # GP^v: add s_t with R(s_{t+1}) + gamma V(s_{t+1}) (lines 10-12)
        added_v = False
        if self.value.is_new(s):
            with torch.no_grad():
                v1 = self.value.predict(s1.unsqueeze(0))[0]  # 1 (0 for an empty GP^v)
                y = self.reward(s1.unsqueeze(0)) + cfg.gamma * v1
            self.value.add(s.unsqueeze(0), y)
            added_v = True
        t["value_add"] = time.perf_counter()
        # eq. 8 backups of all value targets (line 13)
        clipped = 0.0
        for _ in range(cfg.sweeps):
            clipped = self.sweep()
        t["sweep"] = time.perf_counter()
        self.num_steps += 1
        # hyperparameters (lines 9 and 14)
        training_threads = any(tr.running for tr in self.trainers.values())
        if cfg.background:
            self.start_training()
        elif not training_threads and self.num_steps % cfg.train_every == 0:
            self.train_hyperparameters()
        t["train"] = time.perf_counter()
        keys = list(t)
        timings = {k: 1e3 * (t[k] - t[p]) for p, k in zip(keys, keys[1:])}
        timings["total"] = 1e3 * (t["train"] - t["start"])
        for k, v in timings.items():
            self.logger.record(f"time/{k}_ms", v)
        self.logger.record("value/clipped_fraction", clipped)
        return StepInfo(added_d, added_v, clipped, timings)

    def sweep(self) -> float:
        """One eq. 8 backup of every GP^v target over the action grid.

        The backup ``y <- I_R + gamma W K^-1 y`` is not a contraction in general, so each sweep
        is checked: targets that are not finite, or larger in magnitude than
        ``divergence_factor`` times ``max |I_R| / (1 - gamma)`` (the largest expected reward seen
        in any backup, discounted: a bound of the true values), mean the value function is
        diverging. This is counted in ``divergences``, logged as ``value/diverged`` and
        reported with a :class:`~torchgpvi.errors.DivergenceWarning`; the targets are clipped to
        that bound (non-finite ones: the sweep is not applied). With ``divergence="raise"`` a
        :class:`~torchgpvi.errors.DivergenceError` is raised instead and the targets stay.

        Returns:
            the fraction of targets clipped (by the value bounds or the divergence bound; 1.0 if
            the sweep was not applied).
        """
        if len(self.value) == 0:
            return 0.0
        with torch.no_grad():
            S = self.value.inputs
            res = self.q_function.backup(S, self.action_grid)
            values = res.values
            frac = 0.0
            if self.config.value_bounds != "none":
                self._value_low = min(self._value_low, float(res.expected_reward.min()))
                low, high = self._set_value_bounds()
                clipped = (values < low) | (values > high)
                frac = float(clipped.double().mean())
                values = values.clamp(low, high)
            ir_max = res.expected_reward.abs().max()
            v_max = values.abs().max()
            if bool(torch.isfinite(ir_max)):
                self._reward_scale = max(self._reward_scale, float(ir_max))
            bound = (
                self.config.divergence_factor
                * max(self._reward_scale, 1e-12)
                / (1.0 - self.config.gamma)
            )
            finite = bool(torch.isfinite(values).all())
            if not finite or float(v_max) > bound:
                self._diverged(float(v_max), bound, finite)
                if not finite:
                    return 1.0
                over = values.abs() > bound
                frac = max(frac, float(over.double().mean()))
                values = values.clamp(-bound, bound)
            self.value.set_targets(values)
            self.last_backup = res
        return frac

    def _diverged(self, v_max: float, bound: float, finite: bool) -> None:
        self.divergences += 1
        self.logger.record("value/diverged", float(self.divergences))
        what = (
            "the targets were clipped to it"
            if finite
            else "the sweep was not applied (non-finite targets)"
        )
        msg = (
            f"value function diverging: a backup gave |V| up to {v_max:.3g}, above "
            f"{bound:.3g} (divergence_factor x max|I_R| / (1 - gamma)); {what} "
            f"({self.divergences} so far). Bound the values (value_bounds), lower gamma or raise "
            "GP^v's noise"
        )
        if self.config.divergence == "raise":
            raise DivergenceError(msg)
        warnings.warn(msg, DivergenceWarning, stacklevel=3)

    def _set_value_bounds(self) -> tuple[float, float]:
        """Bounds of the true value function (given to the Q-function too, where the GP mean can
        overshoot its targets, if ``bound_expected_value``): ``sup r / (1 - gamma)`` above, and
        below ``inf r / (1 - gamma)`` (``"upper"``, the default; ``-inf`` for a quadratic reward)
        or the heuristic
        ``max(inf r, min I_R) / (1 - gamma)`` (``"both"``), ``min I_R`` being the smallest
        expected reward seen in any backup so far. Measured: the heuristic lower bound binds on
        states whose values the model has not yet learned and slows learning (see
        ``docs/experiments.md``), so only the proven bounds are the default."""
        lo_r, hi_r = self.reward.bounds
        g = self.config.gamma
        low = (
            max(lo_r, self._value_low) / (1 - g)
            if self.config.value_bounds == "both"
            else lo_r / (1 - g)
        )
        high = hi_r / (1 - g)
        if self.config.bound_expected_value:
            self.q_function.value_low, self.q_function.value_high = low, high
        return low, high

    def backup_spectral_radius(self) -> float:
        """Spectral radius of the linear map ``y -> gamma W_pi K^-1 y`` of the greedy backup.

        ``W_pi[i, j] = E[k(s'_i, x_j)]`` for the greedy action at support state ``i``. Below 1
        the backup is a contraction for the current greedy policy; the value bounds guard the
        case above 1. ``O(m^3)``: a diagnostic, not for every step.
        """
        if len(self.value) == 0:
            return 0.0
        with torch.no_grad():
            S = self.value.inputs
            res = self.q_function.backup(S, self.action_grid)
            mu, var = self.next_state(S, res.actions)
            c = self.value.gp._state()
            W = moments.expected_kernel(mu, var, c.X, c.ell, c.sf2, **self.value.gp._per())[0]
            A = self.config.gamma * torch.cholesky_solve(W.T, c.L[0]).T
            return float(torch.linalg.eigvals(A).abs().max())

    # ---------------------------------------------------- hyperparameters
    def train_hyperparameters(self) -> None:
        """One synchronous training round of both GPs; failures are warned about and recorded,
        and the last good hyperparameters stay in use."""
        for name, tr in self.trainers.items():
            try:
                tr.step()
            except TrainerError as exc:
                self._trainer_failed(name, exc)

    def start_training(self) -> None:
        """Start the background trainers (no-op if running)."""
        for tr in self.trainers.values():
            if not tr.running and not tr.failed:
                tr.start()

    def stop_training(self) -> None:
        """Stop the background trainers and put their last results in use.

        On return no thread is running, and hyperparameters a round offered just before it
        ended are applied (so they cannot land later, at an arbitrary call).
        """
        for tr in self.trainers.values():
            tr.stop()
        for gp in (self.dynamics, self.value):
            gp._sync()
        self._poll_trainers()

    def restart_training(self) -> None:
        """Restart failed or stopped background trainers."""
        for tr in self.trainers.values():
            tr.restart()

    def _poll_trainers(self) -> None:
        for name, tr in self.trainers.items():
            try:
                tr.poll()
            except TrainerError as exc:
                self._trainer_failed(name, exc)

    def _trainer_failed(self, name: str, exc: TrainerError) -> None:
        self.trainer_errors.append(exc)
        self.logger.record_text(f"errors/trainer_{name}", str(exc))
        warnings.warn(
            f"{name} hyperparameter training failed ({exc}); controlling with the last good "
            "hyperparameters (call restart_training() to try again)",
            TorchGPVIWarning,
            stacklevel=3,
        )

    def log_models(self, step: int | None = None) -> None:
        """Record support-set sizes and hyperparameters to the logger (no dump)."""
        lg = self.logger
        for name, gp in (("dynamics", self.dynamics), ("value", self.value)):
            lg.record(f"support/{name}", len(gp))
            if len(gp) == 0:
                continue
            if name == "value":
                lg.record("value/target_min", gp.targets.min())
                lg.record("value/target_max", gp.targets.max())
            h = gp.hyperparameters()
            for i in range(h.lengthscale.shape[0]):
                for j in range(h.lengthscale.shape[1]):
                    lg.record(f"hyper/{name}/out{i}/lengthscale{j}", h.lengthscale[i, j])
                lg.record(f"hyper/{name}/out{i}/signal_var", h.outputscale[i])
                lg.record(f"hyper/{name}/out{i}/noise_var", h.noise[i])
            if len(gp) >= 2:
                with torch.no_grad():
                    lg.record(f"hyper/{name}/mll", gp.gp.mll())

    # -------------------------------------------------------- checkpoints
    def _reward_spec(self) -> dict[str, object]:
        r = self.reward
        if type(r) not in (QuadraticReward, SaturatingReward):
            return {"type": "custom"}
        return {
            "type": type(r).__name__,
            "weights": r.weights.detach().cpu().clone(),
            "target": r.target.detach().cpu().clone(),
            "periodic": list(r.periodic),
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint atomically (temporary file, fsync, rename).

        It holds the configuration, the support sets, the hyperparameters, the generator's state
        and the step counter; it loads with ``torch.load(..., weights_only=True)``.
        """
        self._poll_trainers()
        cfg = dataclasses.asdict(self.config)
        cfg["action_low"], cfg["action_high"] = list(cfg["action_low"]), list(cfg["action_high"])
        cfg["periodic"] = list(cfg["periodic"])
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": cfg,
            "dtype": str(self._dtype).removeprefix("torch."),
            "reward": self._reward_spec(),
            "state_dict": _to_cpu(self.state_dict()),
            "rng": self.generator.get_state(),
            "num_steps": self.num_steps,
            "value_low": self._value_low,
            "reward_scale": self._reward_scale,
            "divergences": self.divergences,
        }
        path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pt", dir=folder)
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(payload, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        reward: Reward | None = None,
        device: torch.device | str = "cpu",
        logger: Logger | None = None,
    ) -> OnlineValueIteration:
        """Load a checkpoint written by :meth:`save` (``weights_only=True``: never runs code).

        Args:
            path: the file.
            reward: required if the agent was saved with a custom reward class.
            device: where to put the models.
            logger: logger of the loaded agent.

        Raises:
            CheckpointError: if the file is corrupt, foreign or of another version.
        """
        try:
            ck = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as exc:
            raise CheckpointError(
                f"path: {path} is not a readable torchgpvi checkpoint ({exc})"
            ) from exc
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"path: {path} is not a torchgpvi agent checkpoint")
        if ck.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"path: checkpoint version {ck.get('version')} is not supported")
        try:
            cfg = dict(ck["config"])
            dtype = getattr(torch, ck["dtype"])
            spec = ck["reward"]
            if reward is None:
                if spec["type"] == "custom":
                    raise CheckpointError(
                        "reward: the agent was saved with a custom reward; pass reward="
                    )
                rcls = {"QuadraticReward": QuadraticReward, "SaturatingReward": SaturatingReward}[
                    spec["type"]
                ]
                reward = rcls(
                    spec["weights"], spec["target"], periodic=spec["periodic"], dtype=dtype
                )
            agent = cls(
                cfg.pop("state_dim"),
                cfg.pop("action_low"),
                cfg.pop("action_high"),
                reward,
                device=device,
                dtype=dtype,
                logger=logger,
                **cfg,
            )
            agent.load_state_dict(ck["state_dict"])
            agent.generator.set_state(ck["rng"])
            agent.num_steps = int(ck["num_steps"])
            agent._value_low = float(ck["value_low"])
            agent._reward_scale = float(ck.get("reward_scale", 0.0))
            agent.divergences = int(ck.get("divergences", 0))
            if agent.config.value_bounds != "none" and math.isfinite(agent._value_low):
                agent._set_value_bounds()
        except CheckpointError:
            raise
        except Exception as exc:
            raise CheckpointError(f"path: {path} holds an inconsistent checkpoint ({exc})") from exc
        return agent

    def close(self) -> None:
        """Stop background training and close the logger."""
        for tr in self.trainers.values():
            tr.stop()
        self.logger.close()

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"state_dim={c.state_dim}, actions={self.action_grid.shape[0]}, gamma={c.gamma}, "
            f"|D^d|={len(self.dynamics)}, |D^v|={len(self.value)}"
        )
