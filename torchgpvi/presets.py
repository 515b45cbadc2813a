"""Ready-made agents for the paper's experiments, with the defaults chosen by measurement.

The CLI, the benchmarks and the tests build their agents here, so a default changes in one place.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.logging import Logger
from torchgpvi.rewards import QuadraticReward
from torchgpvi.training import pendulum_value_points

__all__ = ["PENDULUM_DEFAULTS", "pendulum_agent"]

PENDULUM_DEFAULTS: dict[str, Any] = {
    "gamma": 0.97,
    "nu_dynamics": 0.2,
    "nu_value": 0.3,
    "n_actions": 21,
    "epsilon": 0.1,
    "sweeps": 1,
    "train_every": 10,
    "hyper_steps": 50,
    "value_points": 200,
    "value_max_speed": 6.0,
}
"""Settings of :func:`pendulum_agent` (see ``docs/experiments.md`` for how they were chosen)."""


def pendulum_agent(
    seed: int = 0,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    logger: Logger | None = None,
    action_selection: str = "grid",
    **overrides: Any,
) -> OnlineValueIteration:
    """The agent for :class:`~torchgpvi.envs.PaperPendulum` (|a| <= 5 N m, reward -s^2).

    Args:
        seed: seeds the agent's generator and the preloaded value support states.
        device, dtype, logger, action_selection: see :class:`OnlineValueIteration`.
        **overrides: any key of :data:`PENDULUM_DEFAULTS` or :class:`~torchgpvi.agent.AgentConfig`.
    """
    cfg = {**PENDULUM_DEFAULTS, **overrides}
    n_points = int(cfg.pop("value_points"))
    vmax = float(cfg.pop("value_max_speed"))
    rng = np.random.default_rng(seed)
    points = pendulum_value_points(n_points, rng, vmax) if n_points > 0 else None
    return OnlineValueIteration(
        2,
        [-5.0],
        [5.0],
        QuadraticReward([1.0, 1.0], periodic=[0], dtype=dtype),
        periodic=[0],
        value_points=points,
        seed=seed,
        device=device,
        dtype=dtype,
        logger=logger,
        action_selection=action_selection,
        **cfg,
    )
