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
* hyperparameters get a round every ``training.every`` steps.

*When* that work runs is the agent's :class:`~torchgpvi.learning.Learner`'s to decide: the
in-process learner (the default) runs it inside ``observe``; the process learner
(``background=True``, the real-time pacing) in a background process, which calls the same
public steps (:meth:`~OnlineValueIteration.check_transition`,
:meth:`~OnlineValueIteration.learn_transition`, :meth:`~OnlineValueIteration.sweep`).

Predicting the *change* of the state keeps GP^d's zero prior mean at "nothing moves", far better
than a zero next state for a system that moves little per step.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi import checkpoint, sb3, settings
from torchgpvi.config import AgentConfig
from torchgpvi.errors import (
    CheckpointError,
    InputValidationError,
    LearnerError,
    TorchGPVIError,
)
from torchgpvi.gp.online import OnlineGP
from torchgpvi.hyperparameters import HyperparameterSchedule
from torchgpvi.learning import InProcessLearner, Learner, LearnerStats, ProcessLearner, StepInfo
from torchgpvi.learning.base import at_threads
from torchgpvi.logging import Logger, NullLogger, log_models
from torchgpvi.next_state import NextStateModel
from torchgpvi.rewards import Reward
from torchgpvi.utils import wrap_periodic
from torchgpvi.value_guard import ValueGuard
from torchgpvi.value_iteration import BackupResult, QFunction, refine_actions

__all__ = ["OnlineValueIteration", "StepInfo"]


_NUMPY_DTYPES = {torch.float64: np.float64, torch.float32: np.float32}

STATE_LIMIT_WIDTHS = 100.0
"""A state coordinate more than this many widths of the state box outside the box is rejected
(``state`` / ``next_state`` by name): finite but absurd (a sensor glitch, ``1e200``), it would
overflow the kernels and the reward, and poison both GPs."""
STATE_LIMIT_ABS = 1e6
"""Without a state box, the largest ``|coordinate|`` accepted."""


def _at_compute_threads(fn: Any) -> Any:
    """Run the method under the agent's :meth:`~OnlineValueIteration.compute_threads`."""

    @functools.wraps(fn)
    def wrapper(self: OnlineValueIteration, *args: Any, **kwargs: Any) -> Any:
        with self.compute_threads():
            return fn(self, *args, **kwargs)

    return wrapper


class OnlineValueIteration(nn.Module):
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
    inside is torch on ``device``. ``from_env`` / ``learn`` / ``predict`` / ``save`` / ``load``
    are Stable-Baselines3's shape (:mod:`torchgpvi.sb3`).

    Who learns, and when, is the agent's :attr:`learner`: an
    :class:`~torchgpvi.learning.InProcessLearner` by default (every transition learned inside
    ``observe``: right for ``learn``, ``rollout`` and any hand loop on a simulator), a
    :class:`~torchgpvi.learning.ProcessLearner` with ``background=True`` (the wall clock's
    pacing: ``act`` and ``observe`` never wait).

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
            form=cfg.value.form,
            prior_weight=cfg.value.prior_weight,
        )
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
        self.num_timesteps = 0  # environment steps of learn() (SB3's counter)
        self.env: Any = None  # the env from_env / set_env bound (SB3's get_env())
        self.state_names: tuple[str, ...] | None = None
        self.last_backup: BackupResult | None = None
        self.num_sweeps = 0  # sweeps this object ran (a diagnostic; not checkpointed)
        self._limits = self._state_limits(cfg)
        if value_states is not None:
            self.value.add(value_states, torch.zeros(value_states.shape[0], 1, **kw))
        self.learner: Learner = InProcessLearner(self)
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
        if learner is not None and learner.background and learner.alive:
            raise InputValidationError(
                "agent.to(...): the background learner is running on "
                f"{self._device}; call agent.stop_learning() first (and start_learning() "
                "after), or move a checkpoint with OnlineValueIteration.load(path, device=...)"
            )
        self.guard.flush(self.logger)  # its deferred checks hold tensors on the old device
        super()._apply(fn, recurse)
        self._device, self._dtype = probe.device, probe.dtype
        self._box_cpu = tuple(b.to(probe.dtype) for b in self._box_cpu)
        self.q_function.forget()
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

    @staticmethod
    def _state_limits(cfg: AgentConfig) -> tuple[np.ndarray, np.ndarray]:
        """The ``d`` bounds beyond which a state is absurd (:data:`STATE_LIMIT_WIDTHS`)."""
        if cfg.state_low is None:
            lim = np.full(cfg.state_dim, STATE_LIMIT_ABS)
            return -lim, lim
        low, high = np.asarray(cfg.state_low), np.asarray(cfg.state_high)
        width = STATE_LIMIT_WIDTHS * (high - low)
        return low - width, high + width

    def _check_magnitude(self, arr: np.ndarray, name: str) -> None:
        low, high = self._limits
        bad = (arr < low) | (arr > high)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputValidationError(
                f"{name}: coordinate {i} = {arr[i]:.6g} is outside [{low[i]:.6g}, "
                f"{high[i]:.6g}] ({STATE_LIMIT_WIDTHS:g} widths of the state box around it, or "
                f"|x| <= {STATE_LIMIT_ABS:g} without one): not a state of this system"
            )

    def _state_np(self, s: object, name: str) -> np.ndarray | None:
        """The numpy case of :meth:`_state` checked in numpy (not wrapped); ``None``: not it."""
        arr = self._numpy_input(s, self.config.state_dim)
        if arr is not None:
            if not np.isfinite(arr).all():
                raise InputValidationError(f"{name}: contains NaN or inf")
            self._check_magnitude(arr, name)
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
            low, high = (torch.as_tensor(b, dtype=t.dtype, device=t.device) for b in self._limits)
            if bool(((t < low) | (t > high)).any()):  # the general path: one sync
                self._check_magnitude(t.detach().cpu().double().numpy(), name)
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
    def greedy_action(self, state: torch.Tensor) -> torch.Tensor:
        """eq. 2 for one state (``d``) -> ``da`` (grid argmax, optionally refined by gradient).

        No host sync: the state was validated at the boundary, so the internal calls skip
        their input checks."""
        acts = self.config.actions
        with settings.validate_inputs(False):
            with torch.no_grad():
                q = self.q_function.at_state(state, self.action_grid)  # p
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
        with self.compute_threads():
            return self.greedy_action(s).detach().cpu().numpy()

    # ------------------------------------------------------------ observe
    def observe(
        self, state: object, action: object, next_state: object, *, adopt: bool = True
    ) -> StepInfo:
        """Lines 3-14 of Algorithm 1 for one transition, run by the agent's :attr:`learner`:
        learned before this returns (the in-process learner), or sent to the learner process,
        adopting (``adopt``) what it published (the process learner; a real-time loop passes
        ``adopt=False`` and adopts in the tick's slack instead).

        Args:
            state: ``d`` state ``s_t``; action: ``da`` action ``a_t`` (within the bounds);
            next_state: ``d`` observed ``s_{t+1}``.
            adopt: the process learner: also adopt what it published (ignored otherwise).

        Raises:
            InputValidationError: naming the bad argument (``state``, ``action``,
                ``next_state``: shape, NaN/inf, bounds, a state far outside the state box);
                everything is checked before anything changes, so the agent is unchanged.
        """
        with self.compute_threads():
            return self.learner.observe(state, action, next_state, adopt)

    def compute_threads(self) -> contextlib.AbstractContextManager[None]:
        """The torch thread setting the agent's calls run under: ``config.threads`` (restored
        after; a no-op when already set), or with ``threads=None`` the learner's
        (:meth:`~torchgpvi.learning.Learner.control_threads`: one thread beside a learner
        process, else the caller's)."""
        n = self.config.threads
        if n is None:
            return self.learner.control_threads()
        return at_threads(n)

    def check_transition(
        self, state: object, action: object, next_state: object, *, numpy: bool = False
    ) -> tuple[Any, Any, Any]:
        """One transition validated at the boundary, as a learner takes it.

        Args:
            state, next_state: ``d`` states (finite, within :data:`STATE_LIMIT_WIDTHS` box
                widths of the state box); action: ``da`` (within the bounds, clipped onto them).
            numpy: return numpy arrays (to send to a process; not wrapped), else tensors on the
                agent's device with the angles wrapped.

        Returns:
            ``(s, a, s1)``.

        Raises:
            InputValidationError: naming the bad argument.
        """
        if numpy:
            fast = (
                self._state_np(state, "state"),
                self._action_np(action),
                self._state_np(next_state, "next_state"),
            )
            if all(x is not None for x in fast):  # checked in numpy: no tensor, no host sync
                return fast
        s = self._state(state, "state")
        a = self._action(action)
        s1 = self._state(next_state, "next_state")
        if numpy:
            return tuple(x.detach().cpu().numpy() for x in (s, a, s1))  # type: ignore[return-value]
        return s, a, s1

    def learn_transition(
        self, s: torch.Tensor, a: torch.Tensor, s1: torch.Tensor, *, sweeps: int, train: bool
    ) -> StepInfo:
        """Algorithm 1's learning from one transition checked by :meth:`check_transition`:
        GP^d add or project, GP^v addition, ``sweeps`` backups and (``train``) the
        hyperparameter rounds due. The in-process learner passes the configured ``sweeps`` and
        ``train=True``; the learner process batches queued transitions (one set of sweeps per
        batch) and runs the rounds itself, in slices.

        Args:
            s, s1: ``d`` states; a: ``da`` action (tensors on the agent's device, wrapped).
            sweeps: backups of every GP^v target after the additions.
            train: run the hyperparameter rounds due at this transition.
        """
        t = {"start": time.perf_counter()}
        # everything that can fail on the data is computed before anything changes
        target_d = wrap_periodic(s1 - s, self.config.periodic)  # d
        added_v = self.value.is_new(s)
        if added_v:
            with torch.no_grad():
                v1 = self.q_function.value_at(s1.unsqueeze(0))  # 1: V as the backup reads it
                y = (self.reward(s1.unsqueeze(0)) + self.config.gamma * v1).unsqueeze(-1)
        # GP^d: add or project (lines 3-8); the target is the wrapped state change
        added_d = self.dynamics.observe(torch.cat([s, a]), target_d)
        t["dynamics"] = time.perf_counter()
        # GP^v: add s_t with R(s_{t+1}) + gamma V(s_{t+1}) (lines 10-12)
        if added_v:
            self.value.add(s.unsqueeze(0), y)
        t["value_add"] = time.perf_counter()
        # eq. 8 backups of all value targets (line 13)
        clipped = 0.0
        n0 = self.num_sweeps
        for _ in range(sweeps):
            clipped = float(self.sweep())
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
        return StepInfo(added_d, added_v, clipped, timings, self.num_sweeps - n0)

    @_at_compute_threads
    def sweep(self, *, repeated: bool = False) -> torch.Tensor:
        """One eq. 8 backup of every GP^v target over the action grid, checked by the value
        guard (:mod:`torchgpvi.value_guard`: bounds, divergence).

        No host sync in the default ``divergence="warn"`` mode: a diverging sweep is clipped on
        the device and reported when the host next looks (:attr:`divergences`, or the end of
        :meth:`observe`). With ``"raise"`` it is checked at once (one sync) and raises.

        Args:
            repeated: more sweeps on the same models follow (GPDP): let the backup keep its
                linear map (:meth:`QFunction.sweep <torchgpvi.value_iteration.QFunction.sweep>`).

        Returns:
            0-dim tensor, the fraction of targets clipped (1 if the sweep was not applied).

        Raises:
            DivergenceError: with ``divergence="raise"`` when the sweep diverges (the targets
                stay).
        """
        if self.learner.background:
            raise TorchGPVIError(
                "sweep: the background learner sweeps in this mode (see wait_learning(), or "
                "stop_learning() to sweep here)"
            )
        if len(self.value) == 0:
            return torch.zeros((), dtype=self._dtype, device=self._device)
        with torch.no_grad(), settings.validate_inputs(False):  # internal tensors: no checks
            res = self.q_function.sweep(self.action_grid, repeated=repeated)
            out = self.guard.check(res.values, res.expected_reward, self.value.targets[:, 0])
            if self.config.guard.divergence == "raise":
                self.guard.report(out, self.logger)
            else:
                self.guard.defer(out)
            self.value.set_targets(out.values.unsqueeze(-1))
            self.last_backup = res
            self.num_sweeps += 1
        return out.clipped_fraction

    def backup_spectral_radius(self) -> float:
        """Spectral radius of ``y -> gamma W_pi K^-1 y`` for the greedy actions (a diagnostic;
        :meth:`~torchgpvi.value_iteration.QFunction.spectral_radius`)."""
        return float(self.q_function.spectral_radius(self.action_grid))

    # ---------------------------------------------------- hyperparameters
    @_at_compute_threads
    def train_hyperparameters(self) -> None:
        """One synchronous round of both GPs (failures are warned about once and recorded)."""
        self.hyper.train_round()

    def log_models(self) -> None:
        """Record support-set sizes and hyperparameters to the logger (no dump; tags named
        after the coordinates: :func:`torchgpvi.logging.log_models`)."""
        log_models(self, self.logger)

    # ------------------------------------------------------------ learning
    @property
    def learner_stats(self) -> LearnerStats:
        """Where the :attr:`learner` stands (:class:`~torchgpvi.learning.LearnerStats`)."""
        return self.learner.stats

    @property
    def learner_errors(self) -> list[str]:
        """Every learner failure so far (each was warned about once)."""
        return self.learner.errors

    def models_adopted(self) -> None:
        """Called by a learner after it put models computed elsewhere into GP^d / GP^v:
        prepares ``act``'s constants now rather than in the next ``act``."""
        self.q_function.prepare(self.action_grid)

    def adopt_published(self) -> bool:
        """Adopt the newest models the learner published (never blocks; ``False`` with the
        in-process learner, whose models are always current).
        :func:`~torchgpvi.realtime.run_realtime` calls it in each tick's slack, just before
        the next tick (after polling :meth:`learner_caught_up`)."""
        return self.learner.adopt()

    def learner_caught_up(self) -> bool:
        """Whether published models include every observed transition (always with the
        in-process learner); never blocks."""
        return self.learner.caught_up()

    def start_learning(self) -> None:
        """Learn in a background process from now on (the real-time pacing; a no-op if one
        runs): ``observe`` only sends, ``act`` answers from published models. After a
        failure it starts a new process, which first learns every transition the old one
        missed.

        Raises:
            LearnerError: if the process does not start (the learner in use stays).
        """
        old = self.learner
        if old.background and old.alive:
            return
        pending = old.detach() if old.background else None
        learned = pending[0][0] if pending else self.learner_stats.transitions
        dropped = self.learner_stats.dropped
        if not old.background:
            learned = self.num_steps
        try:
            self.learner = ProcessLearner(self, pending, learned=learned, dropped=dropped)
        except LearnerError:
            if pending:  # nothing is lost: learn them here
                self._learn_here(pending)
            raise

    def restart_learning(self) -> None:
        """Start a new learner process after a failure, from the models in use; it learns the
        transitions observed since those models were published first."""
        self.start_learning()

    def stop_learning(self, timeout: float | None = None) -> None:
        """Learn in ``observe`` again (the in-process learner; idempotent). A running learner
        process is waited for (``timeout``); whatever it did not learn (it had failed, hung or
        timed out) is learned here, so no transition is lost."""
        old = self.learner
        if not old.background:
            return
        if old.alive:
            try:
                old.flush(timeout)
            except LearnerError:
                pass  # hung or failed: its transitions are learned below
        pending = old.detach()
        self.learner = InProcessLearner(self)
        self.learner.stats.dropped = old.stats.dropped
        self._learn_here(pending)

    def _learn_here(self, pending: Any) -> None:
        """Learn handed-over transitions in this process (nothing observed is lost)."""
        if not pending:
            return
        self.num_steps = pending[0][0]
        for _, s, a, s1 in pending:
            self.learner.observe(s, a, s1)

    def wait_learning(self, timeout: float | None = None) -> None:
        """Block until the models in use include every observed transition (for evaluations
        between episodes, checkpoints, tests; never in a control loop). A no-op with the
        in-process learner.

        Args:
            timeout: seconds (default ``config.learner.flush_timeout``).

        Raises:
            LearnerError: if the learner process has failed (its models miss transitions:
                :meth:`restart_learning`).
            LearnerTimeoutError: past ``timeout``, or as soon as its heartbeat stops.
        """
        self.learner.flush(timeout)

    # -------------------------------------------------------- checkpoints
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint atomically (:mod:`torchgpvi.checkpoint`), creating missing
        folders; with the process learner, after waiting for it (:meth:`wait_learning`), so
        that the checkpoint's models and step count match.

        It holds the configuration as plain data, the support sets, the hyperparameters, the
        generator's state, the step counter, the value guard's counters and a checksum; it
        loads with ``torch.load(..., weights_only=True)``.

        Raises:
            LearnerError, LearnerTimeoutError: the learner could not be waited for; nothing is
                written.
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
            device: where to put the models (checked first: a device this machine lacks is an
                error naming ``device``, not the file).
            logger: logger of the loaded agent.
            **overrides: settings to change on the loaded agent (e.g. ``projection="none"``;
                see :meth:`~torchgpvi.config.AgentConfig.replace`). The support sets and
                hyperparameters are loaded as saved.

        Raises:
            InputValidationError: naming ``device`` if it does not exist here.
            CheckpointError: if the file is corrupt (its checksum), foreign or of another
                version.
        """
        device = V.check_device(device)
        ck = checkpoint.read(path)
        try:
            agent = checkpoint.restore(cls, ck, reward, device, logger, **overrides)
        except (CheckpointError, InputValidationError, TorchGPVIError):
            raise
        except Exception as exc:
            raise CheckpointError(f"path: {path} holds an inconsistent checkpoint ({exc})") from exc
        return agent

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> OnlineValueIteration:
        """The agent a learner process rebuilds from :func:`~torchgpvi.checkpoint.payload`
        data (in-process learning)."""
        return checkpoint.restore(cls, payload)

    def close(self) -> None:
        """Stop a learner process and close the logger (idempotent; returns within about a
        second)."""
        self.learner.close()
        self.logger.close()

    # ------------------------------------------- Stable-Baselines3's shape
    @classmethod
    def from_env(
        cls,
        env: Any,
        reward: Reward,
        *,
        seed: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        logger: Logger | None = None,
        tensorboard_log: str | os.PathLike[str] | None = None,
        **settings: Any,
    ) -> OnlineValueIteration:
        """An agent for ``env``, bound to it (``agent.env``): sizes, bounds and defaults from
        its ``Box`` spaces (:func:`torchgpvi.sb3.settings_from_spaces`).

        Args:
            env: a Gymnasium env with flat ``Box`` spaces; its observation is the state (``d``).
            reward: the reward of the state (``d``), e.g. a
                :class:`~torchgpvi.rewards.QuadraticReward` towards the goal.
            seed: seeds the agent's generator and the preloaded value states.
            device, dtype, logger: see :class:`OnlineValueIteration`.
            tensorboard_log: a folder: each :meth:`learn` logs to a new TensorBoard run in it
                (``<tb_log_name>_<n>``), as in Stable-Baselines3.
            **settings: any agent setting (flat, e.g. ``nu_dynamics=0.1``; or sections); each
                overrides the derived one.

        Raises:
            InputValidationError: naming the space, reward or setting that does not fit.
        """
        derived, names = sb3.env_settings(env, reward, settings)
        agent = cls(reward, seed=seed, device=device, dtype=dtype, logger=logger, **derived)
        if names is not None and len(names) == agent.config.state_dim:
            agent.state_names = names
        agent.tensorboard_log = tensorboard_log
        agent.set_env(env)
        return agent

    def get_env(self) -> Any:
        """The env :meth:`from_env` or :meth:`set_env` bound (``None``: none)."""
        return self.env

    def set_env(self, env: Any) -> None:
        """Bind ``env`` (its observation must be the agent's state): :meth:`learn`'s default.

        Raises:
            InputValidationError: naming ``env`` if its spaces do not fit the agent.
        """
        sb3.check_env_fits(env, self.config.state_dim, self.config.action_dim)
        self.env = env

    def learn(
        self,
        total_timesteps: int | Any,
        callback: sb3.Callback | None = None,
        log_interval: int = 1,
        tb_log_name: str = "OnlineValueIteration",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        *,
        env: Any = None,
        seed: int | None = None,
        options: Any = None,
        **legacy: Any,
    ) -> OnlineValueIteration:
        """Algorithm 1 online for ``total_timesteps`` environment steps of the bound env
        (:func:`torchgpvi.sb3.learn`; Stable-Baselines3's signature; ``learn(env, n)``, the
        earlier form, still works).

        Args:
            total_timesteps: environment steps (>= 1).
            callback: called after every step with a :class:`~torchgpvi.sb3.LearnStep`;
                returning ``False`` stops learning at once.
            log_interval: episodes between logger dumps of ``rollout/ep_rew_mean``,
                ``time/fps`` and ``time/total_timesteps``.
            tb_log_name: the TensorBoard run's name in ``tensorboard_log`` (if set).
            reset_num_timesteps: start :attr:`num_timesteps` from 0 (else continue it).
            progress_bar: a tqdm bar over the steps, and over the learner's catch-up after
                them with the process learner.
            env: the env (default: the bound one, :meth:`get_env`).
            seed: seeds the env's first reset (default: the agent's ``seed`` the first time
                this agent learns on this env, as SB3 seeds its env with the model's seed;
                later calls continue the env's random stream); options: passed to every
                ``env.reset``.

        Returns:
            the agent itself (``agent.learn(...).save(...)`` chains, as in SB3).

        Raises:
            InputValidationError: naming ``total_timesteps``, ``env`` or ``callback`` before
                any step.
        """
        return sb3.learn(
            self,
            total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
            env=env,
            seed=seed,
            options=options,
            **legacy,
        )

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for observations, vectorised: ``d -> da`` or ``n x d -> n x da``
        (:func:`torchgpvi.sb3.predict`). Greedy by default: unlike SB3's stochastic policies,
        the agent's only randomness is exploration, which an evaluation should not see.

        Args:
            observation: ``d`` or ``n x d`` states (numpy, torch or nested lists).
            state, episode_start: ignored (SB3's recurrent-policy arguments).
            deterministic: greedy actions (``True``) or epsilon-greedy ones.

        Returns:
            ``(actions, None)``: ``da`` or ``n x da`` numpy actions in the bounds.

        Raises:
            InputValidationError: naming ``observation`` (shape, non-finite values).
        """
        with self.compute_threads():
            return sb3.predict(self, observation, deterministic)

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
