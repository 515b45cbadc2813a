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
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from torchgpvi import _validation as V
from torchgpvi import settings
from torchgpvi.action_search import refine_greedy
from torchgpvi.agent_inputs import InputChecks
from torchgpvi.checkpoint import Checkpointing
from torchgpvi.config import AgentConfig
from torchgpvi.errors import (
    InputValidationError,
    TorchGPVIError,
)
from torchgpvi.gp.online import OnlineGP
from torchgpvi.hyperparameters import HyperparameterSchedule
from torchgpvi.learned_reward import check_reward, follow_rewards, make_reward
from torchgpvi.learning import InProcessLearner, Learner, StepInfo
from torchgpvi.learning.base import at_threads
from torchgpvi.learning.owner import LearnerOwner
from torchgpvi.logging import Logger, NullLogger, log_models
from torchgpvi.next_state import NextStateModel
from torchgpvi.rewards import Reward
from torchgpvi.sb3_shape import SB3Shape
from torchgpvi.utils import wrap_periodic
from torchgpvi.value_guard import ValueGuard
from torchgpvi.value_iteration import BackupResult, QFunction

__all__ = ["OnlineValueIteration", "StepInfo"]


def _at_compute_threads(fn: Any) -> Any:
    """Run the method under the agent's :meth:`~OnlineValueIteration.compute_threads`."""

    @functools.wraps(fn)
    def wrapper(self: OnlineValueIteration, *args: Any, **kwargs: Any) -> Any:
        with self.compute_threads():
            return fn(self, *args, **kwargs)

    return wrapper


class OnlineValueIteration(LearnerOwner, SB3Shape, Checkpointing, nn.Module):
    """The paper's agent (Algorithm 1) with epsilon-greedy exploration.

    Two equivalent forms::

        OnlineValueIteration(reward, config)                       # an AgentConfig
        OnlineValueIteration(reward=r, state_dim=2, action_low=[-5], action_high=[5],
                             periodic=[0], seed=0, nu_dynamics=0.2, ...)  # builds the same

    Args:
        reward: the reward of the next state, with a closed-form ``expected`` (eq. 7's I_R);
            ``None``: learn the env's reward from the observed ``(s, a, r)``
            (:mod:`torchgpvi.learned_reward`: ``observe`` then takes each step's ``reward``).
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
        cfg = AgentConfig.from_arguments(
            config, state_dim, action_low, action_high, periodic, seed, settings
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
        self.reward = make_reward(reward, cfg, dtype, self._device)
        self.register_buffer("action_low", torch.tensor(cfg.actions.low, **kw))
        self.register_buffer("action_high", torch.tensor(cfg.actions.high, **kw))
        self.register_buffer("action_grid", cfg.actions.grid(**kw))
        self.dynamics = OnlineGP(
            d + da,
            d,
            nu=cfg.dynamics.nu,
            capacity=cfg.dynamics.budget,
            eviction=cfg.dynamics.eviction,
            scales=cfg.dynamics.scales,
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
            scales=cfg.value.scales,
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
        models = {"dynamics": self.dynamics, "value": self.value}
        if self.learns_reward:
            models["reward"] = self.reward.model
        self.hyper = HyperparameterSchedule(models, cfg.training)
        # exploration draws on the CPU: no device sync for the coin, and checkpoints move
        # across devices
        self.generator = torch.Generator()
        self.generator.manual_seed(cfg.seed)
        self._box_cpu = (
            torch.tensor(cfg.actions.low, dtype=dtype),
            torch.tensor(cfg.actions.high, dtype=dtype),
        )
        self.logger = logger if logger is not None else NullLogger()
        self.num_steps = 0
        self.num_timesteps = 0  # environment steps of learn() (SB3's counter)
        self.env: Any = None  # the env from_env / set_env bound (SB3's get_env())
        self.state_names: tuple[str, ...] | None = None
        self.last_backup: BackupResult | None = None
        self.num_sweeps = 0  # sweeps this object ran (a diagnostic; not checkpointed)
        self.num_constrained = 0  # transitions kept out of GP^d (observe's constrained)
        self.inputs = InputChecks(cfg)
        if value_states is not None:
            self.value.add(value_states, torch.zeros(value_states.shape[0], 1, **kw))
        self.learner: Learner = InProcessLearner(self)
        if cfg.background:
            self.start_learning()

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

    def _state(self, s: object, name: str) -> torch.Tensor:
        return self.inputs.state(s, name, self._dtype, self._device)

    def _action(self, a: object, name: str = "action") -> torch.Tensor:
        return self.inputs.action(a, name, self.action_low, self.action_high)

    def state_change(self, state: object, next_state: object) -> torch.Tensor:
        """The GP^d target for a transition: ``s' - s`` with angle coordinates wrapped (``d``)."""
        s, s1 = self._state(state, "state"), self._state(next_state, "next_state")
        return wrap_periodic(s1 - s, self.config.periodic)

    # ---------------------------------------------------------------- act
    def greedy_action(self, state: torch.Tensor) -> torch.Tensor:
        """eq. 2 for one state (``d``) -> ``da``: the grid argmax, or (``selection="gradient"``)
        that refined by :func:`~torchgpvi.action_search.refine_greedy`.

        No host sync: the state was validated at the boundary, so the internal calls skip
        their input checks."""
        acts = self.config.actions
        with settings.validate_inputs(False):
            with torch.no_grad():
                q = self.q_function.at_state(state, self.action_grid)  # p
                a = self.action_grid[q.argmax()]
            if acts.selection == "gradient":
                a = refine_greedy(
                    self.q_function,
                    state,
                    q,
                    self.action_grid,
                    self.action_low,
                    self.action_high,
                    acts,
                )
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
        self,
        state: object,
        action: object,
        next_state: object,
        *,
        adopt: bool = True,
        constrained: bool = False,
        reward: float | None = None,
    ) -> StepInfo:
        """Lines 3-14 of Algorithm 1 for one transition, run by the agent's :attr:`learner`:
        learned before this returns (the in-process learner), or sent to the learner process,
        adopting (``adopt``) what it published (the process learner; a real-time loop passes
        ``adopt=False`` and adopts in the tick's slack instead).

        Args:
            state: ``d`` state ``s_t``; action: ``da`` action ``a_t`` (within the bounds);
            next_state: ``d`` observed ``s_{t+1}``.
            adopt: the process learner: also adopt what it published (ignored otherwise).
            constrained: a bound of the state, not the free dynamics, decided this step (the
                blimp on the floor: ``v`` stays 0 whatever the thrust). The env says so in its
                step's ``info["constrained"]``, which :func:`~torchgpvi.rollout.rollout`
                passes on. With ``dynamics.constrained="exclude"`` such a transition is kept
                out of GP^d (neither added nor folded in by eq. 9, which would spread the
                bound's dynamics over the whole model); GP^v's addition and the sweeps go on.
                Counted in :attr:`num_constrained` either way.
            reward: the env's reward for this step: learned by GP^r where the agent learns the
                reward (:attr:`learns_reward`; then required), ignored otherwise.

        Raises:
            InputValidationError: naming the bad argument (``state``, ``action``,
                ``next_state``: shape, NaN/inf, bounds, a state far outside the state box);
                everything is checked before anything changes, so the agent is unchanged.
        """
        if not isinstance(constrained, bool):
            raise InputValidationError(f"constrained: expected a bool, got {constrained!r}")
        r = check_reward(reward) if self.learns_reward else None
        with self.compute_threads():
            return self.learner.observe(state, action, next_state, adopt, constrained, r)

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
            state, next_state: ``d`` states (finite, within
                :data:`~torchgpvi.agent_inputs.STATE_LIMIT_WIDTHS` box widths of the state box);
                action: ``da`` (within the bounds, clipped onto them).
            numpy: return numpy arrays (to send to a process; not wrapped), else tensors on the
                agent's device with the angles wrapped.

        Returns:
            ``(s, a, s1)``.

        Raises:
            InputValidationError: naming the bad argument.
        """
        if numpy:
            fast = self.inputs.transition_np(state, action, next_state, self._dtype)
            if fast is not None:  # checked in numpy: no tensor, no host sync
                return fast
        s = self._state(state, "state")
        a = self._action(action)
        s1 = self._state(next_state, "next_state")
        if numpy:
            return tuple(x.detach().cpu().numpy() for x in (s, a, s1))  # type: ignore[return-value]
        return s, a, s1

    def learn_transition(
        self,
        s: torch.Tensor,
        a: torch.Tensor,
        s1: torch.Tensor,
        *,
        sweeps: int,
        train: bool,
        constrained: bool = False,
        reward: float | None = None,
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
            constrained: keep the transition out of GP^d (see :meth:`observe`).
            reward: the step's reward (a learned reward: required, learned by GP^r, and a new
                GP^v state's target is ``r + gamma V(s_{t+1})``; ignored otherwise).
        """
        t = {"start": time.perf_counter()}
        # everything that can fail on the data is computed before anything changes
        reward = check_reward(reward) if self.learns_reward else None
        target_d = wrap_periodic(s1 - s, self.config.periodic)  # d
        added_v = self.value.is_new(s)
        if added_v:
            with torch.no_grad():
                v1 = self.q_function.value_at(s1.unsqueeze(0))  # 1: V as the backup reads it
                r1 = self.reward(s1.unsqueeze(0)) if reward is None else v1.new_full((1,), reward)
                y = (r1 + self.config.gamma * v1).unsqueeze(-1)
        # GP^d: add or project (lines 3-8); the target is the wrapped state change
        if constrained:
            self.num_constrained += 1
            self.logger.record("dynamics/constrained", float(self.num_constrained))
        if constrained and self.config.dynamics.constrained == "exclude":
            added_d = None  # the bound decided the step, not the free dynamics GP^d models
        else:
            added_d = self.dynamics.observe(torch.cat([s, a]), target_d)
        if reward is not None:
            self.reward.observe(s, a, reward)  # GP^r: add or project (eq. 9)
            follow_rewards(self)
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

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"state_dim={c.state_dim}, actions={self.action_grid.shape[0]}, gamma={c.gamma}, "
            f"|D^d|={len(self.dynamics)}, |D^v|={len(self.value)}"
        )
