"""The env's own reward, learned online: GP^r on ``(s, a)`` in the style of GP^d.

Where an agent is given no closed-form reward (``OnlineValueIteration(None, ...)``, or
``from_env(env)`` without one), it learns the reward the env reports at every step:

* **GP^r** is an :class:`~torchgpvi.gp.OnlineGP` with one output on the ``d + da`` inputs
  ``(s_t, a_t)``, target ``r_t``. Its support set grows by the distance criterion (``nu`` and
  per-coordinate ``scales``, :class:`~torchgpvi.config.RewardConfig`), within a budget; an
  observation that is not added is folded into the targets by eq. 9 (the stable gain), so the
  reward, like the dynamics, follows a change of the env. Its hyperparameters get the same rounds
  as GP^d's (:mod:`torchgpvi.hyperparameters`).
* **The backup** reads it at the state and action being backed up, not through the next state:
  ``Q(s, a) = r_hat(s, a) + gamma E[V(s')]`` with ``r_hat`` GP^r's posterior mean
  (``docs/algorithm.md``, "The env's reward, learned"). A reward of the state alone, known in
  closed form, stays the exact path of eq. 7 (``I_R = E[R(s')]``,
  :mod:`torchgpvi.rewards`).
* **A new GP^v support state** ``s_t`` starts at ``r_t + gamma V(s_{t+1})``, the observed reward
  in place of ``R(s_{t+1})``.
* **What the rewards set.** The value guard's bounds are ``[min r, max r] / (1 - gamma)`` over
  the rewards observed (0 included: far from GP^r's data its mean is its zero prior), and, with
  ``ValueConfig.noise_fraction`` (``from_env``'s default), GP^v's noise floor is
  ``(noise_fraction x (max r - min r))^2``: both follow the observed range
  (:func:`follow_rewards`), since a learned reward's range is not known in advance.
* **Optimism** (``RewardConfig.optimism``, off by default): the backup reads an upper confidence
  bound ``r_hat + beta sigma_r`` instead of the mean, with GP^r's lengthscales bounded by a
  fraction of the box (``lengthscale_fraction``), so that unvisited ``(s, a)`` look rewarding
  where the env's reward gives no gradient to follow (no upper value bound then).

The in-process learner learns GP^r (``learn``, ``rollout``, any hand loop); the process learner
(``background=True``) refuses a learned reward by name.

Shapes: states ``... x d``, actions ``... x da`` (broadcast), rewards ``...``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from torchgpvi.config import AgentConfig
from torchgpvi.errors import InputValidationError
from torchgpvi.gp.online import OnlineGP
from torchgpvi.next_state import NextStateModel
from torchgpvi.rewards import Reward

__all__ = ["LearnedReward", "check_reward", "follow_rewards", "make_reward"]

FLOOR_STEP = 1.21
"""GP^v's noise floor is raised once the floor the observed range asks for exceeds the one in
use by this factor (the range grew by 10 %): each raise refactorises GP^v."""


def check_reward(reward: object) -> float:
    """An env's reward for one step as a float, validated at the boundary.

    Raises:
        InputValidationError: naming ``reward`` if it is missing, not a real number or not
            finite.
    """
    if reward is None:
        raise InputValidationError(
            "reward: this agent learns the env's reward; pass the step's reward "
            "(observe(s, a, s1, reward=r))"
        )
    if isinstance(reward, bool):
        raise InputValidationError(f"reward: expected a real number, got {reward!r}")
    try:
        value = float(reward)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InputValidationError(f"reward: expected a real number, got {reward!r}") from exc
    if not math.isfinite(value):
        raise InputValidationError(f"reward: expected a finite number, got {value}")
    return value


class LearnedReward(nn.Module):
    """GP^r: the env's reward ``r(s, a)`` learned from observed ``(s, a, r)``.

    Args:
        state_dim, action_dim: ``d``, ``da``.
        config: the support set (``nu``, ``scales``, budget, eviction, eq. 9, noise floor).
        periodic: the state's angle coordinates.
        dtype, device: of GP^r.

    Attributes:
        model: GP^r, an :class:`~torchgpvi.gp.OnlineGP` (``d + da`` inputs, one output).
        low, high: the smallest and largest reward observed (``inf`` / ``-inf`` before any).
    """

    learned = True

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        config: Any,
        periodic: tuple[int, ...] = (),
        *,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.dim, self.action_dim = int(state_dim), int(action_dim)
        self.periodic = tuple(periodic)
        self.optimism = float(config.optimism)
        bounds = None
        if config.lengthscale_fraction is not None:
            bounds = (1e-4, tuple(config.lengthscale_fraction * w for w in config.scales))
        self.model = OnlineGP(
            self.dim + self.action_dim,
            1,
            nu=config.nu,
            capacity=config.budget,
            eviction=config.eviction,
            scales=config.scales,
            projection=config.projection,
            periodic=self.periodic,
            noise_floor=config.noise_floor,
            lengthscale_bounds=bounds,
            dtype=dtype,
            device=device,
        )
        self.low, self.high = math.inf, -math.inf
        # GP^r at GP^v's support states x the grid, kept across sweeps (GP^d's machinery)
        self._support_queries = NextStateModel(self.model, (), include_noise=False)

    @property
    def bounds(self) -> tuple[float, float]:
        """``(min, max)`` of the rewards observed and 0 (``(-inf, inf)`` before any)."""
        if self.low > self.high:
            return (-math.inf, math.inf)
        return (min(self.low, 0.0), max(self.high, 0.0))

    @property
    def spread(self) -> float:
        """``max r - min r`` over the rewards observed (0 before two)."""
        return max(self.high - self.low, 0.0)

    def observe(self, state: torch.Tensor, action: torch.Tensor, reward: float) -> bool:
        """Take one ``(s, a, r)`` (``d``, ``da``, a float checked by :func:`check_reward`): add
        it to GP^r's support set, or fold it into the targets (eq. 9).

        Returns:
            True if it was added.
        """
        added = self.model.observe(torch.cat([state, action]), reward)
        self.low, self.high = min(self.low, reward), max(self.high, reward)
        return added

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``r_hat(s, a)``, GP^r's posterior mean, plus ``optimism x`` its standard deviation
        where ``optimism > 0``: ``... x d`` and ``... x da`` (broadcast) -> ``...`` (0 before
        any observation: the zero prior mean)."""
        batch = torch.broadcast_shapes(states.shape[:-1], actions.shape[:-1])
        if len(self.model) == 0:
            return states.new_zeros(batch)
        x = torch.cat(
            [states.expand(*batch, self.dim), actions.expand(*batch, self.action_dim)], dim=-1
        )
        mean, var = self.model.predict(x)
        if self.optimism > 0.0:
            return mean[..., 0] + self.optimism * var[..., 0].clamp_min(0.0).sqrt()
        return mean[..., 0]

    def at_state(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``r_hat(state, a)`` for one ``d`` state over the ``p x da`` grid -> ``p``, through
        the factor's kept :class:`~torchgpvi.gp.factor.ActionGrid` (float64) as ``act``
        reads GP^d (:meth:`~torchgpvi.value_iteration.QFunction.at_state`)."""
        if len(self.model) == 0 or state.dtype != torch.float64:
            return self(state.unsqueeze(0), actions)
        f = self.model.factor()
        mean, latent = f.at_actions(state, f.action_grid(actions), self.periodic)
        if self.optimism > 0.0:
            return mean[0] + self.optimism * latent[0].clamp_min(0.0).sqrt()
        return mean[0]

    def on_support(self, support: OnlineGP, actions: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` at every pair of ``support``'s ``m`` states (GP^v's) and the
        ``p x da`` grid -> ``m x p`` (no gradients), with the query side kept across calls in a
        :class:`~torchgpvi.gp.FixedQueries` that follows both GPs' change events (a sweep after
        an eq. 9 projection costs one matrix product)."""
        m, p = len(support), actions.shape[0]
        if len(self.model) == 0:
            return actions.new_zeros(m, p)
        mean, var = self._support_queries.support_plan(support, actions).predict()
        out = mean[:, 0]
        if self.optimism > 0.0:
            out = out + self.optimism * var[:, 0].clamp_min(0.0).sqrt()
        return out.reshape(m, p)

    def forget(self) -> None:
        """Drop the kept queries (after a move to another device or dtype)."""
        self._support_queries.forget()

    def cache_key(self) -> object:
        """What a kept backup operator must match: GP^r's factor (a new one on any change of
        its data or hyperparameters; ``None`` while empty)."""
        return self.model.factor() if len(self.model) else None

    def get_extra_state(self) -> dict[str, float]:
        return {"low": self.low, "high": self.high}

    def set_extra_state(self, state: dict[str, float]) -> None:
        self.low, self.high = float(state["low"]), float(state["high"])

    def extra_repr(self) -> str:
        return f"state_dim={self.dim}, action_dim={self.action_dim}, |D^r|={len(self.model)}"


def make_reward(
    reward: object, config: AgentConfig, dtype: torch.dtype, device: torch.device
) -> Reward | LearnedReward:
    """The agent's reward: ``reward`` (a closed-form :class:`~torchgpvi.rewards.Reward` of the
    state, or a :class:`LearnedReward` as a checkpoint rebuilds it) on ``dtype`` / ``device``,
    or, for ``None``, a new :class:`LearnedReward` from ``config.reward_model``.

    Raises:
        InputValidationError: naming ``reward`` (another type, or another dimension).
    """
    if reward is None:
        return LearnedReward(
            config.state_dim,
            config.action_dim,
            config.reward_model,
            config.periodic,
            dtype=dtype,
            device=device,
        )
    if not isinstance(reward, (Reward, LearnedReward)):
        raise InputValidationError(
            f"reward: expected a torchgpvi Reward (or None: learn the env's reward), got "
            f"{type(reward).__name__}"
        )
    if reward.dim != config.state_dim:
        raise InputValidationError(
            f"reward: dimension {reward.dim} != state_dim {config.state_dim}"
        )
    return reward.to(dtype=dtype, device=device)


def follow_rewards(agent: Any) -> None:
    """Set what the observed rewards decide for an agent with a learned reward (a no-op
    otherwise): the value guard's bounds and, with ``value.noise_fraction``, GP^v's noise floor
    (raised only, by :data:`FLOOR_STEP` at least; the agent's configuration records it, so a
    checkpoint rebuilds GP^v with it)."""
    reward = agent.reward
    if not getattr(reward, "learned", False) or reward.low > reward.high:
        return
    lo, hi = reward.bounds
    if reward.optimism > 0.0:
        hi = math.inf  # the optimistic bonus is not a reward observed: no upper bound
    gamma = agent.config.gamma
    agent.guard.low, agent.guard.high = lo / (1.0 - gamma), hi / (1.0 - gamma)
    frac = agent.config.value.noise_fraction
    if frac is None:
        return
    floor = (frac * reward.spread) ** 2
    if floor > FLOOR_STEP * agent.value.noise_floor:
        agent.value.set_noise_floor(floor)
        agent.config = agent.config.replace(value_noise_floor=floor)
