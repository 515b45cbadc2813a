"""Ready-made agents for the paper's experiments, with the defaults chosen by measurement.

The CLI, the benchmarks and the tests build their agents here, so a default changes in one place.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchgpvi._validation import check_int, check_positive
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.errors import InputValidationError
from torchgpvi.logging import Logger
from torchgpvi.rewards import QuadraticReward
from torchgpvi.training import pendulum_value_points

__all__ = [
    "PENDULUM_DEFAULTS",
    "pendulum_agent",
    "BLIMP_DEFAULTS",
    "blimp_agent",
    "blimp_value_points",
]

PENDULUM_DEFAULTS: dict[str, Any] = {
    "gamma": 0.995,
    "nu_dynamics": 0.2,
    "nu_value": 0.2,
    "value_noise_floor": 30.0,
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


# ------------------------------------------------------------------------------------- blimp
BLIMP_DEFAULTS: dict[str, Any] = {
    "gamma": 0.9,
    "nu_dynamics": 0.04,
    "nu_value": 0.5,
    "n_actions": 41,
    "epsilon": 0.1,
    "sweeps": 3,
    "train_every": 10,
    "hyper_steps": 50,
    "value_points": 100,
    "value_d_range": (-1.0, 2.0),
    "value_max_speed": 0.5,
    "projection": "posterior",
}
"""Settings of :func:`blimp_agent` (see ``docs/experiments.md``, "Blimp altitude control online").

From the paper (Sec. VII-B): 100 preloaded value states, ``nu_dynamics = 0.04``, 41 thrust
commands (0.05 grid on ``[-1, 1]``), ``epsilon = 0.1``, reward ``-d^2``. Measured here:
``gamma = 0.9`` and ``sweeps = 3`` (0.97 or one sweep per step learn more slowly and leave
larger altitude offsets), value states uniform in ``d in [-1, 2] m`` (altitude 0-3 m) and
``|v| <= 0.5 m/s`` (a wider speed range, 0.8 m/s, left offsets of 0.2 m), ``nu_value = 0.5``
so that GP^v keeps (nearly) the paper's 100 points. ``projection`` is the eq. 9 update of GP^d
(``"posterior"``, ``"literal"`` or ``"none"``).
"""


def blimp_value_points(
    n: int,
    rng: np.random.Generator,
    d_range: tuple[float, float] = (-1.0, 2.0),
    max_speed: float = 0.5,
) -> np.ndarray:
    """``n x 2`` blimp states ``(d, v)`` uniform in ``d_range`` (m) x ``[-max_speed, max_speed]``
    (m/s), drawn from ``rng``."""
    n = check_int(n, "n", minimum=1)
    lo, hi = (float(x) for x in d_range)
    if not hi > lo:
        raise InputValidationError(f"d_range: expected low < high, got {d_range!r}")
    max_speed = check_positive(max_speed, "max_speed")
    return np.stack([rng.uniform(lo, hi, n), rng.uniform(-max_speed, max_speed, n)], axis=-1)


def blimp_agent(
    seed: int = 0,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    logger: Logger | None = None,
    **overrides: Any,
) -> OnlineValueIteration:
    """The agent for :class:`~torchgpvi.envs.Blimp` (thrust in ``[-1, 1]``, reward ``-d^2``).

    The state is ``(d, v)`` (m, m/s) with ``d = h* - h``; the reward ``-d^2`` ignores ``v``.

    Args:
        seed: seeds the agent's generator and the preloaded value support states.
        device, dtype, logger: see :class:`OnlineValueIteration`.
        **overrides: any key of :data:`BLIMP_DEFAULTS` or :class:`~torchgpvi.agent.AgentConfig`.
            ``value_points = 0`` starts with an empty GP^v; ``projection`` sets the eq. 9 update
            of GP^d (``AgentConfig.dynamics_projection``, saved in checkpoints).

    Raises:
        InputValidationError: for a bad override (naming it).
    """
    cfg = {**BLIMP_DEFAULTS, **overrides}
    seed = check_int(seed, "seed", minimum=0)
    n_points = check_int(cfg.pop("value_points"), "value_points", minimum=0)
    d_range = tuple(cfg.pop("value_d_range"))
    vmax = float(check_positive(cfg.pop("value_max_speed"), "value_max_speed"))
    projection = cfg.pop("projection")
    if projection not in ("posterior", "literal", "none"):
        raise InputValidationError(
            f"projection: expected 'posterior', 'literal' or 'none', got {projection!r}"
        )
    if len(d_range) != 2:
        raise InputValidationError(f"value_d_range: expected (low, high), got {d_range!r}")
    rng = np.random.default_rng(seed)
    points = blimp_value_points(n_points, rng, d_range, vmax) if n_points > 0 else None
    agent = OnlineValueIteration(
        2,
        [-1.0],
        [1.0],
        QuadraticReward([1.0, 0.0], dtype=dtype),
        value_points=points,
        seed=seed,
        device=device,
        dtype=dtype,
        logger=logger,
        dynamics_projection=projection,
        **cfg,
    )
    return agent
