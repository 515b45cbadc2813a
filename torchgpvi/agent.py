"""Algorithm 1 of the paper: online value iteration with GP dynamics and GP value models.

:class:`OnlineValueIteration` owns its models (GP^d, GP^v), its action grid and its random
generator; everything else has its own place: the configuration (:mod:`torchgpvi.config`), the
value guard (:mod:`torchgpvi.value_guard`), the hyperparameter schedule
(:mod:`torchgpvi.hyperparameters`), checkpoints (:mod:`torchgpvi.checkpoint`) and the backup
itself (:mod:`torchgpvi.value_iteration`). Per transition ``(s_t, a_t, s_{t+1})``,
:meth:`~OnlineValueIteration.observe` runs lines 3-14 of Algorithm 1:

* GP^d (one output per state coordinate, inputs ``(s, a)``, targets the state *change*, angles
  wrapped) adds the transition if it is farther than ``nu`` from its support set, otherwise
  projects it onto the targets (eq. 9, the stable form);
* GP^v adds ``s_t`` if it is farther than its ``nu`` from its support states, with the initial
  target ``R(s_{t+1}) + gamma V(s_{t+1})`` (line 11);
* all GP^v targets are backed up by eq. 8 over the action grid (``sweeps`` times), guarded;
* hyperparameters get a round every ``training.every`` steps, or train in the background.

Predicting the *change* of the state keeps GP^d's zero prior mean at "nothing moves", far better
than a zero next state for a system that moves little per step.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi import checkpoint, settings
from torchgpvi.anytime import AnytimeMixin, LearnerStats
from torchgpvi.config import AgentConfig
from torchgpvi.errors import CheckpointError, InputValidationError, TorchGPVIError
from torchgpvi.gp.online import OnlineGP
from torchgpvi.hyperparameters import HyperparameterSchedule
from torchgpvi.learner import BackgroundLearner
from torchgpvi.logging import Logger, NullLogger
from torchgpvi.rewards import Reward
from torchgpvi.sb3 import SB3Mixin
from torchgpvi.utils import wrap_periodic
from torchgpvi.value_guard import ValueGuard
from torchgpvi.value_iteration import (
    BackupResult,
    GridGreedy,
    NextStateModel,
    QFunction,
    refine_actions,
)

__all__ = ["OnlineValueIteration", "StepInfo"]


_NUMPY_DTYPES = {torch.float64: np.float64, torch.float32: np.float32}


@dataclass
class StepInfo:
    """What :meth:`OnlineValueIteration.observe` did (for logging and tests)."""

    added_dynamics: bool | None
    added_value: bool | None
    clipped_fraction: float
    timings_ms: dict[str, float] = field(default_factory=dict)


class OnlineValueIteration(SB3Mixin, AnytimeMixin, nn.Module):
    """The paper's agent (Algorithm 1) with epsilon-greedy exploration.

    Two equivalent forms::

        OnlineValueIteration(reward, config)                       # an AgentConfig
        OnlineValueIteration(reward=r, state_dim=2, action_low=[-5], action_high=[5],
                             periodic=[0], seed=0, nu_dynamics=0.2, ...)  # builds the same

    Args:
        reward: the reward of the next state, with a closed-form ``expected`` (eq. 7's I_R).
        config: the :class:`~torchgpvi.config.AgentConfig`; or give ``state_dim``,
            ``action_low``, ``action_high`` and settings instead.
        state_dim: ``d`` (keyword form).
        action_low, action_high: ``da`` action bounds (keyword form).
        periodic: indices of the state's angle coordinates.
        seed: seeds the agent's generator (exploration) and GP^v's preloaded states.
        value_states: explicit ``m x d`` GP^v support states to preload (targets 0) instead of
            the ``config.value.preload`` states drawn in the state box.
        device, dtype: of all models (float64 by default).
        logger: a :class:`~torchgpvi.logging.Logger` (default: none).
        **settings: further settings, flat (``nu_dynamics=0.2``, see
            :data:`~torchgpvi.config.FLAT_KEYS`) or nested (``dynamics={"nu": 0.2}``); applied
            on top of ``config`` if one is given.

    ``act`` and ``observe`` take and return numpy arrays (the environment boundary); everything
    inside is torch on ``device``.

    Raises:
        InputValidationError: naming the bad argument or setting.
    """

    def __init__(
        self,
        reward: Reward | None = None,
        config: AgentConfig | None = None,
        *,
        state_dim: int | None = None,
        action_low: Sequence[float] | float | None = None,
        action_high: Sequence[float] | float | None = None,
        periodic: Sequence[int] | None = None,
        seed: int | None = None,
        value_states: object | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        logger: Logger | None = None,
        **settings: Any,
    ) -> None:
        super().__init__()
        cfg = self._build_config(
            config, state_dim, action_low, action_high, periodic, seed, settings
        )
        if not isinstance(reward, Reward):
            raise InputValidationError(
                f"reward: expected a torchgpvi Reward, got {type(reward).__name__}"
            )
        if reward.dim != cfg.state_dim:
            raise InputValidationError(
                f"reward: dimension {reward.dim} != state_dim {cfg.state_dim}"
            )
        if dtype not in (torch.float32, torch.float64):
            raise InputValidationError(f"dtype: expected float32 or float64, got {dtype}")
        self.config = cfg
        self._device, self._dtype = torch.device(device), dtype
        kw = {"dtype": dtype, "device": self._device}
        d, da = cfg.state_dim, cfg.action_dim
        if value_states is None:
            value_states = cfg.initial_value_states()
        if value_states is not None:
            value_states = V.as_tensor(value_states, "value_states", ndim=2, last_dim=d, **kw)
        self.reward = reward.to(**kw)
        self.register_buffer("action_low", torch.tensor(cfg.actions.low, **kw))
        self.register_buffer("action_high", torch.tensor(cfg.actions.high, **kw))
        self.register_buffer("action_grid", self._make_grid())
        self.dynamics = OnlineGP(
            d + da,
            d,
            nu=cfg.dynamics.nu,
            capacity=cfg.dynamics.budget,
            eviction=cfg.dynamics.eviction,
            projection=cfg.dynamics.projection,
            periodic=cfg.periodic,
            noise_floor=cfg.dynamics.noise_floor,
            **kw,
        )
        self.value = OnlineGP(
            d,
            1,
            nu=cfg.value.nu,
            capacity=cfg.value.budget,
            eviction=cfg.value.eviction,
            projection="none",
            periodic=cfg.periodic,
            noise_floor=cfg.value.noise_floor,
            **kw,
        )
        self.next_state = NextStateModel(self.dynamics, cfg.periodic)
        self.q_function = QFunction(
            self.next_state,
            self.value,
            self.reward,
            cfg.gamma,
            cfg.value.truncation,
            cutoff=cfg.value.cutoff,
        )
        self.grid_greedy = GridGreedy(self.q_function)
        self.guard = ValueGuard(cfg.guard, self.reward.bounds, cfg.gamma)
        self.hyper = HyperparameterSchedule(
            {"dynamics": self.dynamics, "value": self.value}, cfg.training
        )
        # exploration draws on the CPU: no device sync for the coin, and checkpoints move
        # across devices
        self.generator = torch.Generator()
        self.generator.manual_seed(cfg.seed)
        self._box_cpu = (
            torch.tensor(cfg.actions.low, dtype=dtype),
            torch.tensor(cfg.actions.high, dtype=dtype),
        )
        self._box_np = (np.asarray(cfg.actions.low), np.asarray(cfg.actions.high))
        self.logger = logger if logger is not None else NullLogger()
        self.num_steps = 0
        self.last_backup: BackupResult | None = None
        self.num_sweeps = 0  # sweeps this object ran (a diagnostic; not checkpointed)
        self.learner: BackgroundLearner | None = None
        self.learner_stats = LearnerStats()
        self.learner_errors: list[str] = []
        if value_states is not None:
            self.value.add(value_states, torch.zeros(value_states.shape[0], 1, **kw))
        if cfg.background:
            self.start_learning()

    @staticmethod
    def _build_config(config, state_dim, action_low, action_high, periodic, seed, settings):
        top = {"periodic": periodic, "seed": seed}
        extra = {k: v for k, v in top.items() if v is not None}
        if config is None:
            if state_dim is None or action_low is None or action_high is None:
                raise InputValidationError(
                    "config: give an AgentConfig, or state_dim, action_low and action_high"
                )
            return AgentConfig.create(
                state_dim=state_dim,
                action_low=action_low,
                action_high=action_high,
                **extra,
                **settings,
            )
        if not isinstance(config, AgentConfig):
            raise InputValidationError(
                f"config: expected an AgentConfig, got {type(config).__name__}"
            )
        if state_dim is not None or action_low is not None or action_high is not None:
            raise InputValidationError(
                "state_dim/action_low/action_high: already in config; change them with "
                "config.replace(...)"
            )
        return config.replace(**extra, **settings) if extra or settings else config

    # ------------------------------------------------------------ moving
    def _apply(self, fn: Any, recurse: bool = True) -> OnlineValueIteration:
        """What ``agent.to(device, dtype)``, ``.double()``, ``.float()``, ``.cuda()`` and
        ``.cpu()`` do: move every tensor (support sets, hyperparameters, buffers) as
        :class:`torch.nn.Module` does, then follow it: the agent's device and dtype, and every
        cache derived from the models (factorisations, the backup's query side and kept map,
        ``act``'s constants) are rebuilt on first use. The generator stays on the CPU.

        Raises:
            InputValidationError: before anything moves, if the target dtype is not float32 or
                float64, or a background learner or a hyperparameter thread is running (it
                holds models on the old device: ``stop_learning()`` first, or move a checkpoint
                with :meth:`load`'s ``device``).
        """
        probe = fn(torch.zeros((), dtype=self._dtype, device=self._device))
        if probe.dtype not in (torch.float32, torch.float64):
            raise InputValidationError(
                f"dtype: an agent computes in float32 or float64, not {probe.dtype}"
            )
        learner = getattr(self, "learner", None)
        if learner is not None and learner.alive:
            raise InputValidationError(
                "agent.to(...): the background learner is running on "
                f"{self._device}; call agent.stop_learning() first (and start_learning() "
                "after), or move a checkpoint with OnlineValueIteration.load(path, device=...)"
            )
        if any(tr.running for tr in self.hyper.trainers.values()):
            raise InputValidationError(
                "agent.to(...): a hyperparameter trainer thread is running; stop it first"
            )
        for gp in (self.dynamics, self.value):
            gp.apply_offered()  # offered hyperparameters land before the move
        self.guard.flush(self.logger)  # its deferred checks hold tensors on the old device
        super()._apply(fn, recurse)
        self._device, self._dtype = probe.device, probe.dtype
        self._box_cpu = tuple(b.to(probe.dtype) for b in self._box_cpu)
        for gp in (self.dynamics, self.value):
            gp.gp._data_moved()  # new factors, support features and input version
        self.q_function.forget()
        self.grid_greedy.forget()
        return self

    # ------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return self._device

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    @property
    def logger(self) -> Logger:
        """Where the agent's per-step tags go (settable; the hyperparameter schedule follows)."""
        return self._logger

    @logger.setter
    def logger(self, value: Logger) -> None:
        self._logger = value
        if "hyper" in self.__dict__:
            self.hyper.logger = value

    @property
    def trainer_errors(self) -> list[BaseException]:
        """Every hyperparameter-training failure so far (each was warned about once)."""
        return self.hyper.errors

    @property
    def trainers(self):
        """The :class:`~torchgpvi.gp.HyperparameterTrainer` of each model, by name."""
        return self.hyper.trainers

    @property
    def divergences(self) -> int:
        """Sweeps the value guard found diverging (reporting any not yet reported)."""
        self.guard.flush(self.logger)
        return self.guard.divergences

    def _make_grid(
        self, points: int | None = None, like: torch.Tensor | None = None
    ) -> torch.Tensor:
        acts = self.config.actions
        points = acts.grid_points if points is None else points
        kw = (
            {"dtype": self._dtype, "device": self._device}
            if like is None
            else {"dtype": like.dtype, "device": like.device}
        )
        axes = [torch.linspace(lo, hi, points, **kw) for lo, hi in zip(acts.low, acts.high)]
        mesh = torch.meshgrid(*axes, indexing="ij")
        return torch.stack([m.reshape(-1) for m in mesh], dim=-1)  # p x da

    @property
    def coarse_grid(self) -> torch.Tensor:
        """``coarse_points^da x da``: the start grid of the ``"gradient"`` backup (made once
        per device and dtype of :attr:`action_grid`)."""
        grid = self.action_grid
        cached = self.__dict__.get("_coarse")
        if cached is None or cached[0] is not grid:
            cached = (grid, self._make_grid(self.config.actions.coarse_points, like=grid))
            self.__dict__["_coarse"] = cached
        return cached[1]

    def _numpy_input(self, x: object, size: int) -> np.ndarray | None:
        """``x`` as a fresh array of the agent's dtype if it is the control loop's case (a
        floating numpy vector of ``size``), checked in numpy (no tensor op, no host sync);
        ``None`` for anything else (the general path validates it)."""
        np_dtype = _NUMPY_DTYPES.get(self._dtype)
        if np_dtype is None or not isinstance(x, np.ndarray) or x.shape != (size,):
            return None
        if x.dtype.kind != "f":
            return None
        return x.astype(np_dtype, copy=True)

    def _state_np(self, s: object, name: str) -> np.ndarray | None:
        """The numpy case of :meth:`_state` checked in numpy (not wrapped); ``None``: not it."""
        arr = self._numpy_input(s, self.config.state_dim)
        if arr is not None and not np.isfinite(arr).all():
            raise InputValidationError(f"{name}: contains NaN or inf")
        return arr

    def _action_np(self, a: object, name: str = "action") -> np.ndarray | None:
        """The numpy case of :meth:`_action` checked and clipped in numpy; ``None``: not it."""
        arr = self._numpy_input(a, self.config.action_dim)
        if arr is None:
            return None
        low, high = self._box_np
        tol = 1e-9 * (high - low)
        if not np.isfinite(arr).all():
            raise InputValidationError(f"{name}: contains NaN or inf")
        if ((arr < low - tol) | (arr > high + tol)).any():
            raise InputValidationError(
                f"{name}: {arr.tolist()} outside the bounds "
                f"[{self.config.actions.low}, {self.config.actions.high}]"
            )
        return np.clip(arr, low, high).astype(arr.dtype)

    def _state(self, s: object, name: str) -> torch.Tensor:
        arr = self._state_np(s, name)
        if arr is not None:
            t = torch.from_numpy(arr).to(self._device)
        else:
            t = V.as_tensor(s, name, dtype=self._dtype, device=self._device)
            if t.shape != (self.config.state_dim,):
                raise InputValidationError(
                    f"{name}: expected shape ({self.config.state_dim},), got {tuple(t.shape)}"
                )
        return wrap_periodic(t, self.config.periodic)

    def _action(self, a: object, name: str = "action") -> torch.Tensor:
        arr = self._action_np(a, name)
        if arr is not None:
            return torch.from_numpy(arr).to(self._device)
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
                f"[{self.config.actions.low}, {self.config.actions.high}]"
            )
        return t.clamp(self.action_low, self.action_high)

    def state_change(self, state: object, next_state: object) -> torch.Tensor:
        """The GP^d target for a transition: ``s' - s`` with angle coordinates wrapped (``d``)."""
        s, s1 = self._state(state, "state"), self._state(next_state, "next_state")
        return wrap_periodic(s1 - s, self.config.periodic)

    # ---------------------------------------------------------------- act
    def greedy_action(self, state: torch.Tensor, bonus: float = 0.0) -> torch.Tensor:
        """eq. 2 for one state (``d``) -> ``da`` (grid argmax, optionally refined by gradient);
        ``bonus``: the grid argmax of ``Q + bonus x`` GP^d's relative latent variance instead
        (see ``AgentConfig.exploration_bonus``; the refinement still climbs ``Q``).

        No host sync: the state was validated at the boundary, so the internal calls skip
        their input checks."""
        acts = self.config.actions
        with settings.validate_inputs(False):
            with torch.no_grad():
                q = self.grid_greedy(state, self.action_grid, bonus=bonus)  # p
                a = self.action_grid[q.argmax()]
            if acts.selection == "gradient":
                a, _ = refine_actions(
                    self.q_function,
                    state.unsqueeze(0),
                    a.unsqueeze(0),
                    self.action_low,
                    self.action_high,
                    steps=acts.gradient_steps,
                    lr=acts.gradient_lr,
                )
                a = a[0]
        return a

    def act(self, state: object, explore: bool = True) -> np.ndarray:
        """Choose an action for ``state`` (``d``): epsilon-greedy if ``explore``, else greedy.

        Returns:
            ``da`` numpy array within the action bounds.
        """
        s = self._state(state, "state")
        if explore and self.config.epsilon > 0:
            kw = {"generator": self.generator, "dtype": self._dtype}
            u = torch.rand(1, **kw)
            r = torch.rand(self.config.action_dim, **kw)
            if bool(u < self.config.epsilon):  # CPU tensors: no device sync
                low, high = self._box_cpu
                return (low + r * (high - low)).numpy()
        bonus = self.config.exploration_bonus if explore else 0.0
        return self.greedy_action(s, bonus).detach().cpu().numpy()

    # ------------------------------------------------------------ observe
    def observe(
        self, state: object, action: object, next_state: object, *, adopt: bool = True
    ) -> StepInfo:
        """Lines 3-14 of Algorithm 1 for one transition.

        In background mode the transition is only queued for the learner, and (``adopt``) the
        learner's newest models are adopted (:meth:`adopt_published`); a real-time loop passes
        ``adopt=False`` and adopts in the tick's slack instead.

        Args:
            state: ``d`` state ``s_t``; action: ``da`` action ``a_t`` (within the bounds);
            next_state: ``d`` observed ``s_{t+1}``.
            adopt: background mode: also adopt what the learner published (ignored in the
                deterministic mode, where ``observe`` learns itself).

        Raises:
            InputValidationError: naming the bad argument; the agent is unchanged then.
        """
        if self.learner is not None:  # the learner validates and wraps again; send numpy
            fast = (
                self._state_np(state, "state"),
                self._action_np(action),
                self._state_np(next_state, "next_state"),
            )
            if all(x is not None for x in fast):  # checked in numpy: no tensor, no host sync
                return self.record_transition(*fast, adopt)  # type: ignore[arg-type]
        s = self._state(state, "state")
        a = self._action(action)
        s1 = self._state(next_state, "next_state")
        if self.learner is not None:
            arrays = (x.detach().cpu().numpy() for x in (s, a, s1))
            return self.record_transition(*arrays, adopt)
        return self._learn(s, a, s1, sweeps=self.config.sweeps, train=True)

    def _learn(
        self, s: torch.Tensor, a: torch.Tensor, s1: torch.Tensor, *, sweeps: int, train: bool
    ) -> StepInfo:
        """Algorithm 1's learning from one validated transition: GP^d add or project, GP^v
        addition, ``sweeps`` backups and (``train``) the hyperparameter schedule. The
        deterministic ``observe`` passes the configured ``sweeps`` and ``train=True``; the
        background learner batches queued transitions (one set of sweeps per batch) and runs
        the rounds itself, in slices."""
        t = {"start": time.perf_counter()}
        # GP^d: add or project (lines 3-8); the target is the wrapped state change
        added_d = self.dynamics.observe(
            torch.cat([s, a]), wrap_periodic(s1 - s, self.config.periodic)
        )
        t["dynamics"] = time.perf_counter()
        # GP^v: add s_t with R(s_{t+1}) + gamma V(s_{t+1}) (lines 10-12)
        added_v = self.value.is_new(s)
        if added_v:
            with torch.no_grad():
                v1 = self.value.predict(s1.unsqueeze(0))[0]  # 1 x 1 (0 for an empty GP^v)
                y = self.reward(s1.unsqueeze(0)).unsqueeze(-1) + self.config.gamma * v1
            self.value.add(s.unsqueeze(0), y)
        t["value_add"] = time.perf_counter()
        # eq. 8 backups of all value targets (line 13)
        clipped = 0.0
        for _ in range(sweeps):
            clipped = float(self.sweep())
        if sweeps and self.config.sweep_tolerance > 0:
            self._sweeps_to_tolerance(self.config.sweep_limit - sweeps)
        self.guard.flush(self.logger)
        t["sweep"] = time.perf_counter()
        self.num_steps += 1
        # hyperparameters (lines 9 and 14)
        if train:
            self.hyper.after_step(self.num_steps)
        t["train"] = time.perf_counter()
        keys = list(t)
        timings = {k: 1e3 * (t[k] - t[p]) for p, k in zip(keys, keys[1:])}
        timings["total"] = 1e3 * (t["train"] - t["start"])
        for k, v in timings.items():
            self.logger.record(f"time/{k}_ms", v)
        self.logger.record("value/clipped_fraction", clipped)
        return StepInfo(added_d, added_v, clipped, timings)

    def sweep(self, *, repeated: bool = False) -> torch.Tensor:
        """One eq. 8 backup of every GP^v target over the action grid (or, with
        ``backup="gradient"``, a coarse grid refined by gradient ascent), checked by the value
        guard (:mod:`torchgpvi.value_guard`: bounds, divergence).

        No host sync in the default ``divergence="warn"`` mode: a diverging sweep is clipped on
        the device and reported when the host next looks (:attr:`divergences`, or the end of
        :meth:`observe`). With ``"raise"`` it is checked at once (one sync) and raises.

        Args:
            repeated: more sweeps on the same models follow (:meth:`converge_values`, GPDP):
                let the backup keep its linear map (:meth:`QFunction.backup
                <torchgpvi.value_iteration.QFunction.backup>`).

        Returns:
            0-dim tensor, the fraction of targets clipped (1 if the sweep was not applied).

        Raises:
            DivergenceError: with ``divergence="raise"`` when the sweep diverges (the targets
                stay).
        """
        if self.learner is not None:
            raise TorchGPVIError(
                "sweep: the background learner sweeps in this mode (see wait_learning())"
            )
        if len(self.value) == 0:
            return torch.zeros((), dtype=self._dtype, device=self._device)
        with torch.no_grad(), settings.validate_inputs(False):  # internal tensors: no checks
            acts = self.config.actions
            if acts.backup == "gradient":
                res = self.q_function.backup_gradient(
                    self.value.inputs,
                    self.coarse_grid,
                    self.action_low,
                    self.action_high,
                    steps=acts.gradient_steps,
                    lr=acts.gradient_lr,
                )
            else:
                res = self.q_function.backup(self.value.inputs, self.action_grid, repeated=repeated)
            out = self.guard.check(res.values, res.expected_reward, self.value.targets[:, 0])
            if self.config.guard.divergence == "raise":
                self.guard.report(out, self.logger)
            else:
                self.guard.defer(out)
            self.value.set_targets(out.values.unsqueeze(-1))
            self.last_backup = res
            self.num_sweeps += 1
        return out.clipped_fraction

    def converge_values(
        self,
        tolerance: float | None = None,
        max_sweeps: int | None = None,
        *,
        guard: bool | None = None,
    ) -> int:
        """Sweep until the largest target change of a sweep is at most ``tolerance`` times
        the largest ``|target|`` (warm-started from the current targets).

        Repeated sweeps on unchanged models reuse the backup's linear map (see
        :class:`~torchgpvi.value_iteration.QFunction`), so each after the second is one
        matrix-vector product. Where the backup is not a contraction the loop ends at the
        guard or at ``max_sweeps`` (the value guard still bounds the targets).

        Args:
            tolerance: the relative change (default ``config.sweep_tolerance``; must be > 0).
            max_sweeps: the most sweeps (default ``config.sweep_limit``).
            guard: also stop at the first sweep whose largest change exceeds the previous
                sweep's (default ``config.sweep_guard``).

        Returns:
            the number of sweeps run.
        """
        if self.learner is not None:
            raise TorchGPVIError(
                "converge_values: the background learner sweeps in this mode (see wait_learning())"
            )
        tol = self.config.sweep_tolerance if tolerance is None else tolerance
        tol = V.check_in_range(tol, "tolerance", 0.0, math.inf, low_inclusive=False)
        limit = self.config.sweep_limit if max_sweeps is None else max_sweeps
        limit = V.check_int(limit, "max_sweeps", minimum=0)
        if guard is not None and not isinstance(guard, bool):
            raise InputValidationError(f"guard: expected a bool, got {guard!r}")
        n = self._sweeps_to_tolerance(limit, tol, guard)
        self.guard.flush(self.logger)
        return n

    def _sweeps_to_tolerance(
        self, limit: int, tolerance: float | None = None, guard: bool | None = None
    ) -> int:
        """At most ``limit`` sweeps, stopping after the first whose largest target change is
        within the tolerance or (``guard``) larger than the sweep before's (one host sync per
        sweep: the stopping rule)."""
        tol = self.config.sweep_tolerance if tolerance is None else tolerance
        guard = self.config.sweep_guard if guard is None else guard
        n = 0
        last = None
        while n < limit and len(self.value) > 0:
            before = self.value.targets[:, 0]
            self.sweep(repeated=True)
            n += 1
            after = self.value.targets[:, 0]
            change = (after - before).abs().max()
            if bool(change <= tol * after.abs().max().clamp_min(1e-12)):
                break
            if guard and last is not None and bool(change > last):
                break  # the backup expands here: more sweeps would amplify it
            last = change
        self.logger.record("value/converge_sweeps", float(n))
        return n

    def backup_spectral_radius(self) -> float:
        """Spectral radius of ``y -> gamma W_pi K^-1 y`` for the greedy actions (a diagnostic;
        :meth:`~torchgpvi.value_iteration.QFunction.spectral_radius`)."""
        return float(self.q_function.spectral_radius(self.action_grid))

    # ---------------------------------------------------- hyperparameters
    def train_hyperparameters(self) -> None:
        """One synchronous round of both GPs (failures are warned about once and recorded)."""
        self.hyper.train_round()

    def log_models(self) -> None:
        """Record support-set sizes and hyperparameters to the logger (no dump; tags named
        after the coordinates: :func:`torchgpvi.logging.log_models`)."""
        from torchgpvi.logging import log_models

        log_models(self, self.logger)

    # -------------------------------------------------------- checkpoints
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint atomically (:mod:`torchgpvi.checkpoint`).

        It holds the configuration as plain data, the support sets, the hyperparameters, the
        generator's state, the step counter and the value guard's counters; it loads with
        ``torch.load(..., weights_only=True)``.
        """
        self.wait_learning()
        checkpoint.write(checkpoint.payload(self), path)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        reward: Reward | None = None,
        device: torch.device | str = "cpu",
        logger: Logger | None = None,
        **overrides: Any,
    ) -> OnlineValueIteration:
        """Load a checkpoint written by :meth:`save` (``weights_only=True``: never runs code).

        Args:
            path: the file.
            reward: required if the agent was saved with a custom reward class.
            device: where to put the models.
            logger: logger of the loaded agent.
            **overrides: settings to change on the loaded agent (e.g. ``projection="none"``;
                see :meth:`~torchgpvi.config.AgentConfig.replace`). The support sets and
                hyperparameters are loaded as saved.

        Raises:
            CheckpointError: if the file is corrupt, foreign or of another version.
        """
        ck = checkpoint.read(path)
        try:
            agent = checkpoint.restore(cls, ck, reward, device, logger, **overrides)
        except (CheckpointError, InputValidationError, TorchGPVIError):
            raise
        except Exception as exc:
            raise CheckpointError(f"path: {path} holds an inconsistent checkpoint ({exc})") from exc
        return agent

    def close(self) -> None:
        """Stop the background learner and close the logger (idempotent)."""
        self.stop_learning()
        self.logger.close()

    def __enter__(self) -> OnlineValueIteration:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"state_dim={c.state_dim}, actions={self.action_grid.shape[0]}, gamma={c.gamma}, "
            f"|D^d|={len(self.dynamics)}, |D^v|={len(self.value)}"
        )
