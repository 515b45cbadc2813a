"""A Stable-Baselines3-shaped face of the agent: ``from_env``, ``learn``, ``predict``.

:class:`~torchgpvi.OnlineValueIteration` inherits :class:`SB3Mixin`; the paper's loop (``act`` /
``observe``) stays as it is, and these methods are built on it::

    env = torchgpvi.wrappers.CosSinToAngle(gym.make("Pendulum-v1"))
    agent = OnlineValueIteration.from_env(env, QuadraticReward([1.0, 0.1], periodic=[0]))
    agent.learn(env, total_timesteps=2_000)
    action, _ = agent.predict(observation)            # d -> da;  n x d -> n x da
    agent.save("agent.pt"); agent = OnlineValueIteration.load("agent.pt", device="cpu")

The observation of the env given to ``from_env`` / ``learn`` is the agent's state; adapt it with
the Gymnasium wrappers of :mod:`torchgpvi.wrappers`.

Defaults derived from the spaces (:func:`settings_from_spaces`), so that a new env works without
tuning; each is calibrated on the pendulum preset (:data:`torchgpvi.presets.PENDULUM`, whose
values ``docs/experiments.md`` measured) and overridden by any setting given:

* a bounded observation box ``[low, high]`` becomes ``state_low`` / ``state_high`` and GP^v is
  preloaded with ``value_points = 100 d`` states drawn in it (the pendulum: 200), at most
  ``capacity_value`` when that is given;
* ``nu`` of both support sets is ``0.032 x`` the smallest width of the state box and the action
  box (the pendulum: ``0.032 x 2 pi = 0.2``); with an unbounded box the config default stays;
* GP^v's noise floor is ``(0.12 x (max r - min r))^2`` over the preloaded states (the
  pendulum: 30);
* the periodic coordinates are the env's ``periodic`` attribute (set by
  :class:`~torchgpvi.wrappers.CosSinToAngle` and the package's envs), else the reward's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from torchgpvi import _validation as V
from torchgpvi import settings as numerics
from torchgpvi.errors import InputValidationError
from torchgpvi.rewards import Reward
from torchgpvi.rollout import Step, rollout
from torchgpvi.wrappers import env_attr

if TYPE_CHECKING:
    from torchgpvi.agent import OnlineValueIteration
    from torchgpvi.logging import Logger

__all__ = ["LearnStep", "SB3Mixin", "settings_from_spaces"]

NU_FRACTION = 0.032
"""``nu`` as a fraction of the smallest box width (the pendulum preset: 0.2 / 2 pi)."""
VALUE_POINTS_PER_DIM = 100
"""Preloaded GP^v states per state dimension (the pendulum preset: 200 for d = 2)."""
VALUE_NOISE_FRACTION = 0.12
"""GP^v's noise standard deviation as a fraction of the reward's range over the state box."""


@dataclass(frozen=True)
class LearnStep:
    """What a :meth:`SB3Mixin.learn` callback receives after each environment step.

    Attributes:
        num_timesteps: environment steps of this ``learn`` call so far (this one included).
        episode: 1-based episode index within this ``learn`` call.
        step: the transition (:class:`~torchgpvi.rollout.Step`: state, action, reward, ...).
        agent: the learning agent.
    """

    num_timesteps: int
    episode: int
    step: Step
    agent: Any


Callback = Callable[[LearnStep], "bool | None"]


class _Stop(Exception):
    """Raised inside the roll-out's step hook when the callback returns ``False``."""


def _flat_box(space: object, name: str) -> spaces.Box:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise InputValidationError(f"{name}: expected a flat gymnasium Box, got {space!r}")
    return space


def settings_from_spaces(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    reward: Reward,
    periodic: Sequence[int] | None = None,
) -> dict[str, Any]:
    """The settings :meth:`SB3Mixin.from_env` derives from the spaces (see the module docs).

    Args:
        observation_space: flat ``Box`` of ``d`` coordinates (the agent's state).
        action_space: flat ``Box`` of ``da`` finite bounds.
        reward: the reward of the state (``reward.dim == d``).
        periodic: indices of angle coordinates (``None``: the reward's).

    Returns:
        Keyword settings for :class:`~torchgpvi.config.AgentConfig.create` (``state_dim``,
        ``action_low``, ``action_high``, ``periodic``, and, for a bounded box, ``state_low``,
        ``state_high``, ``value_points``, ``nu_dynamics``, ``nu_value``,
        ``value_noise_floor``).

    Raises:
        InputValidationError: naming the space or reward that does not fit.
    """
    obs = _flat_box(observation_space, "observation_space")
    act = _flat_box(action_space, "action_space")
    if not act.is_bounded("both"):
        raise InputValidationError("action_space: needs finite bounds on every action")
    d = obs.shape[0]
    if not isinstance(reward, Reward):
        raise InputValidationError(
            f"reward: expected a torchgpvi Reward, got {type(reward).__name__}"
        )
    if reward.dim != d:
        raise InputValidationError(f"reward: dimension {reward.dim} != observation size {d}")
    periodic = tuple(reward.periodic if periodic is None else periodic)
    a_low = np.asarray(act.low, dtype=np.float64)
    a_high = np.asarray(act.high, dtype=np.float64)
    out: dict[str, Any] = {
        "state_dim": d,
        "action_low": a_low.tolist(),
        "action_high": a_high.tolist(),
        "periodic": list(periodic),
    }
    low = np.asarray(obs.low, dtype=np.float64)
    high = np.asarray(obs.high, dtype=np.float64)
    for i in periodic:  # an angle's box is one period whatever the space says
        low[i], high[i] = -math.pi, math.pi
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return out
    widths = np.concatenate([high - low, a_high - a_low])
    nu = NU_FRACTION * float(widths.min())
    n = VALUE_POINTS_PER_DIM * d
    states = np.random.default_rng(0).uniform(low, high, size=(n, d))
    with torch.no_grad():
        r = reward(torch.as_tensor(states, dtype=reward.weights.dtype)).double()
    spread = float(r.max() - r.min()) if n > 1 else 1.0
    out.update(
        state_low=low.tolist(),
        state_high=high.tolist(),
        value_points=n,
        nu_dynamics=nu,
        nu_value=nu,
        value_noise_floor=max((VALUE_NOISE_FRACTION * spread) ** 2, 1e-6),
    )
    return out


def _value_budget(settings: dict[str, Any]) -> int | None:
    """GP^v's budget as ``settings`` leave it (a flat key, a ``value`` section, or the
    default)."""
    from torchgpvi.config import ValueConfig

    if "capacity_value" in settings:
        return settings["capacity_value"]
    section = settings.get("value")
    if isinstance(section, ValueConfig):
        return section.budget
    if isinstance(section, dict) and "budget" in section:
        return section["budget"]
    return ValueConfig().budget


class SB3Mixin:
    """``from_env``, ``learn`` and ``predict`` in Stable-Baselines3's shape (``save`` / ``load``
    are the agent's own). Mixed into :class:`~torchgpvi.OnlineValueIteration`."""

    state_names: tuple[str, ...] | None = None
    """The state coordinates' names, from the env given to :meth:`from_env` (TensorBoard tags)."""

    @classmethod
    def from_env(
        cls,
        env: gym.Env,
        reward: Reward,
        *,
        seed: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        logger: Logger | None = None,
        **settings: Any,
    ) -> OnlineValueIteration:
        """An agent for ``env``: sizes, bounds and defaults from its ``Box`` spaces.

        Args:
            env: a Gymnasium env (wrapped as needed) with flat ``Box`` observation and action
                spaces; its observation is the agent's state (``d``).
            reward: the reward of the state (``d``), e.g. a
                :class:`~torchgpvi.rewards.QuadraticReward` towards the goal.
            seed: seeds the agent's generator and the preloaded value states.
            device, dtype, logger: see :class:`~torchgpvi.OnlineValueIteration`.
            **settings: any agent setting (flat, e.g. ``nu_dynamics=0.1``, ``gamma=0.99``,
                ``capacity_dynamics=300``; or sections); each overrides the derived one
                (:func:`settings_from_spaces`).

        Returns:
            the agent; ``agent.state_names`` holds the env's coordinate names if it has them.

        Raises:
            InputValidationError: naming the space, reward or setting that does not fit.
        """
        periodic = env_attr(env, "periodic")
        derived = settings_from_spaces(
            env.observation_space,
            env.action_space,
            reward,
            None if periodic is None else tuple(periodic),
        )
        cap = _value_budget(settings)
        if cap is not None and "value_points" in derived and "value_points" not in settings:
            derived["value_points"] = min(derived["value_points"], int(cap))  # fits the budget
        derived.update(settings)
        agent = cls(reward, seed=seed, device=device, dtype=dtype, logger=logger, **derived)
        names = env_attr(env, "state_names")
        if names is not None and len(names) == agent.config.state_dim:
            agent.state_names = tuple(str(n) for n in names)
        return agent

    def learn(
        self,
        env: gym.Env,
        total_timesteps: int,
        callback: Callback | None = None,
        progress_bar: bool = False,
        *,
        seed: int | None = None,
        options: Mapping[str, Any] | None = None,
    ) -> OnlineValueIteration:
        """Algorithm 1 online for ``total_timesteps`` environment steps.

        Episodes run through :func:`torchgpvi.rollout.rollout` with the agent as its learner
        (epsilon-greedy ``act``, ``observe`` on every transition); an episode ends when the env
        terminates or truncates, and the last one is cut at the step budget.

        Args:
            env: the env (its observation is the state; the one given to :meth:`from_env`).
            total_timesteps: environment steps (>= 1).
            callback: called after every step with a :class:`LearnStep`; returning ``False``
                stops learning at once (``None``, ``True`` or anything else continues). Unlike
                Stable-Baselines3's ``BaseCallback``, a plain callable, and only ``False``
                stops.
            progress_bar: a tqdm bar over the steps (needs ``tqdm``, a dependency).
            seed: seeds the env's first reset (later episodes continue its random stream).
            options: passed to every ``env.reset``.

        Returns:
            the agent itself (``agent.learn(...).save(...)`` chains, as in SB3).

        Raises:
            InputValidationError: naming ``total_timesteps`` or ``env`` before any step.
        """
        total = V.check_int(total_timesteps, "total_timesteps", minimum=1)
        obs = _flat_box(env.observation_space, "env")
        if obs.shape != (self.config.state_dim,):
            raise InputValidationError(
                f"env: observation shape {obs.shape} != the agent's state "
                f"({self.config.state_dim},)"
            )
        if callback is not None and not callable(callback):
            raise InputValidationError("callback: expected a callable or None")
        bar = None
        if progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, unit="step")
        done, episode = 0, 0

        def on_step(step: Step) -> None:
            nonlocal done
            done += 1
            if bar is not None:
                bar.update(1)
            if callback is not None and callback(LearnStep(done, episode, step, self)) is False:
                raise _Stop

        try:
            while done < total:
                episode += 1
                rollout(
                    env,
                    self.act,
                    learner=self,
                    max_steps=total - done,
                    seed=seed if episode == 1 else None,
                    options=options,
                    on_step=on_step,
                )
        except _Stop:
            pass
        finally:
            if bar is not None:
                bar.close()
        self.wait_learning()  # type: ignore[attr-defined]  # returns with the learner caught up
        return self  # type: ignore[return-value]

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for observations, vectorised: ``d -> da`` or ``n x d -> n x da``.

        The greedy action is the argmax of ``Q(s, .)`` over the action grid for all
        observations at once (one ``n x p`` evaluation); with ``deterministic=False`` each
        observation's action is replaced, with probability ``epsilon``, by a uniform random one
        from the agent's generator. ``actions.selection="gradient"`` is not applied here (use
        :meth:`act` for refined actions).

        Args:
            observation: ``d`` or ``n x d`` states (numpy, torch or nested lists).
            state, episode_start: ignored (SB3's recurrent-policy arguments).
            deterministic: greedy actions (``True``) or epsilon-greedy ones.

        Returns:
            ``(actions, None)``: ``da`` or ``n x da`` numpy float64 actions in the bounds.

        Raises:
            InputValidationError: naming ``observation`` (shape, non-finite values).
        """
        from torchgpvi.utils import wrap_periodic

        cfg = self.config
        kw = {"dtype": self.dtype, "device": self.device}
        x = V.as_tensor(observation, "observation", ndim=(1, 2), last_dim=cfg.state_dim, **kw)
        single = x.ndim == 1
        s = wrap_periodic(x.reshape(-1, cfg.state_dim), cfg.periodic)  # n x d
        with numerics.validate_inputs(False), torch.no_grad():  # checked at the boundary
            q, _ = self.q_function(s.unsqueeze(1), self.action_grid.unsqueeze(0))  # n x p
            a = self.action_grid[q.argmax(dim=-1)]  # n x da
            if not deterministic and cfg.epsilon > 0:
                # drawn where the agent's generator lives (the CPU), then moved
                gkw = {"generator": self.generator, "dtype": self.dtype}
                gkw["device"] = self.generator.device
                coin = torch.rand(s.shape[0], 1, **gkw).to(self.device) < cfg.epsilon
                u = torch.rand(s.shape[0], cfg.action_dim, **gkw).to(self.device)
                rand = self.action_low + u * (self.action_high - self.action_low)
                a = torch.where(coin, rand, a)
        out = a.cpu().numpy()
        return (out[0] if single else out), None
