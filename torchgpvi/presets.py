"""Ready-made agents for the paper's experiments, with the defaults chosen by measurement.

Each preset is a frozen :class:`~torchgpvi.config.AgentConfig` (:data:`PENDULUM`,
:data:`BLIMP`); :func:`pendulum_agent`, :func:`blimp_agent` and :func:`gpdp_agent` build agents
from them. The CLI, the experiments, the benchmarks and the tests build their agents here, so a
default changes in one place. ``docs/experiments.md`` has the measurements behind each value.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from torchgpvi._validation import check_int
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.config import (
    ActionConfig,
    AgentConfig,
    DynamicsConfig,
    TrainingConfig,
    ValueConfig,
)
from torchgpvi.logging import Logger
from torchgpvi.rewards import QuadraticReward

__all__ = [
    "BLIMP",
    "PENDULUM",
    "blimp_agent",
    "blimp_config",
    "gpdp_agent",
    "pendulum_agent",
    "pendulum_config",
]

PENDULUM = AgentConfig(
    state_dim=2,
    actions=ActionConfig(low=(-5.0,), high=(5.0,), grid_points=21),
    periodic=(0,),
    state_low=(-math.pi, -6.0),
    state_high=(math.pi, 6.0),
    gamma=0.995,
    epsilon=0.1,
    sweeps=1,
    dynamics=DynamicsConfig(nu=0.2, budget=150, eviction="informative"),
    value=ValueConfig(nu=0.2, budget=250, eviction="informative", noise_floor=30.0, preload=200),
    training=TrainingConfig(every=10, steps=50, value_until=300),
)
"""The agent for :class:`~torchgpvi.envs.PaperPendulum` (|a| <= 5 N m, reward ``-(phi^2 +
omega^2)``): 200 value states preloaded in ``[-pi, pi) x [-6, 6] rad/s``, ``nu = 0.2`` for both
support sets, GP^v's noise floor 30, ``gamma = 0.995`` (``docs/experiments.md``). Budgets of 150
GP^d and 250 GP^v points with informative eviction keep the cost flat however long the agent
lives; on the 10-seed curve they beat oldest-first from episode 6 (``docs/performance.md``).
GP^v's hyperparameters are fixed after 300 transitions (``value_train_until=300``, the end of
episode 6; GP^d's rounds go on): refitted in every round, GP^v followed its own backed-up
targets and balanced seeds wandered off (1.03 x to 1.15-1.25 x); fixed after 300 transitions,
76 % of seeds 0-9's and 57 % of the held-out seeds 10-19's seed-episodes 5-20 are within
1.10 x of the optimum (refitted: 52 % and 46 %), and no seed is lost. At 200 transitions three
held-out seeds had no reliable swing-up yet and never learned one (``docs/experiments.md``)."""

BLIMP = AgentConfig(
    state_dim=2,
    actions=ActionConfig(low=(-1.0,), high=(1.0,), grid_points=41),
    state_low=(-1.0, -0.5),
    state_high=(2.0, 0.5),
    gamma=0.9,
    epsilon=0.1,
    sweeps=3,
    dynamics=DynamicsConfig(nu=0.04, budget=100, eviction="informative", projection="posterior"),
    value=ValueConfig(nu=0.5, preload=100),
    training=TrainingConfig(every=10, steps=50),
)
"""The agent for :class:`~torchgpvi.envs.Blimp` (thrust in ``[-1, 1]``, reward ``-d^2``; the
state is ``(d, v)`` in m, m/s with ``d = h* - h``). From the paper (Sec. VII-B): 100 preloaded
value states, ``nu_dynamics = 0.04``, 41 thrust commands, ``epsilon = 0.1``. Measured here:
``gamma = 0.9`` and ``sweeps = 3`` (0.97 or one sweep per step learn more slowly and leave larger
altitude offsets), value states uniform in ``d in [-1, 2] m`` and ``|v| <= 0.5 m/s`` (0.8 m/s left
offsets of 0.2 m), ``nu_value = 0.5`` so that GP^v keeps (nearly) the paper's 100 points, and a
GP^d budget of 100 points with informative eviction (unbounded, GP^d grew to 239-423 points in
300 s; the paper used 69; over seeds 0-2 the steady-state error after 300 s was 0.035 m median
at 100 points against 0.052 m unbounded, 0.043 m at 150 and 0.104 m at 69)."""


def pendulum_config(**overrides: Any) -> AgentConfig:
    """:data:`PENDULUM` with ``overrides`` (see :meth:`AgentConfig.replace`; ``seed`` too).

    Raises:
        InputValidationError: naming a bad or unknown setting.
    """
    return PENDULUM.replace(**overrides) if overrides else PENDULUM


def blimp_config(**overrides: Any) -> AgentConfig:
    """:data:`BLIMP` with ``overrides`` (see :meth:`AgentConfig.replace`)."""
    return BLIMP.replace(**overrides) if overrides else BLIMP


def pendulum_agent(
    seed: int = 0,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    logger: Logger | None = None,
    **overrides: Any,
) -> OnlineValueIteration:
    """The agent for :class:`~torchgpvi.envs.PaperPendulum` (:data:`PENDULUM`), learning in
    process (every transition in ``observe``: the pacing of a simulator, reproducible);
    ``background=True``, or :func:`~torchgpvi.realtime.run_realtime` (which starts it), gives
    the process learner of the wall clock.

    Args:
        seed: seeds the agent's generator and the preloaded value support states.
        device, dtype, logger: see :class:`~torchgpvi.OnlineValueIteration`.
        **overrides: settings changed from the preset (``nu_dynamics=0.5``, ``value_points=0``,
            ``action_selection="gradient"``...).
    """
    config = pendulum_config(seed=check_int(seed, "seed", minimum=0), **overrides)
    reward = QuadraticReward([1.0, 1.0], periodic=[0], dtype=dtype)
    return OnlineValueIteration(reward, config, device=device, dtype=dtype, logger=logger)


def blimp_agent(
    seed: int = 0,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    logger: Logger | None = None,
    **overrides: Any,
) -> OnlineValueIteration:
    """The agent for :class:`~torchgpvi.envs.Blimp` (:data:`BLIMP`; reward ``-d^2``), learning
    in process; ``background=True`` gives the process learner of the wall clock.

    Args:
        seed: seeds the agent's generator and the preloaded value support states.
        device, dtype, logger: see :class:`~torchgpvi.OnlineValueIteration`.
        **overrides: settings changed from the preset; ``projection="none"`` switches GP^d's
            eq. 9 update off, ``value_points=0`` starts with an empty GP^v.
    """
    config = blimp_config(seed=check_int(seed, "seed", minimum=0), **overrides)
    reward = QuadraticReward([1.0, 0.0], dtype=dtype)
    return OnlineValueIteration(reward, config, device=device, dtype=dtype, logger=logger)


def gpdp_agent(
    points: np.ndarray,
    *,
    seed: int = 0,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    **overrides: Any,
) -> OnlineValueIteration:
    """The agent holding GPDP's models on the pendulum: the pendulum preset with every
    transition kept (``nu_dynamics = 0``, no budget) and GP^v fixed on ``points`` (``nu_value``
    huge, no budget).

    Args:
        points: ``n x 2`` sampled states, GP^v's support set (targets 0).
        seed: the agent's generator seed.
        device, dtype: see :class:`~torchgpvi.OnlineValueIteration`.
        **overrides: settings changed from that (``gamma``, ``n_actions``...).
    """
    config = pendulum_config(
        seed=check_int(seed, "seed", minimum=0),
        nu_dynamics=0.0,
        nu_value=1e9,
        value_points=0,
        capacity_dynamics=None,  # every transition and every sampled state: no budgets
        capacity_value=None,
        background=False,  # GPDP is offline: its sweeps run in the caller
        value_form="gp",  # GPDP's value model is the GP posterior mean (Deisenroth et al.)
    )
    if overrides:
        config = config.replace(**overrides)
    reward = QuadraticReward([1.0, 1.0], periodic=[0], dtype=dtype)
    return OnlineValueIteration(reward, config, value_states=points, device=device, dtype=dtype)
