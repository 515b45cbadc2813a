"""Gymnasium environments of the paper, registered by id when this package is imported.

========================================  ====================================================
id                                        environment
========================================  ====================================================
``torchgpvi/PaperPendulum-v0``            :class:`~torchgpvi.envs.pendulum.PaperPendulum`
``torchgpvi/BlimpAltitude-v0``            :class:`~torchgpvi.envs.blimp.Blimp`, no mass change
``torchgpvi/BlimpMassChange-v0``          :class:`~torchgpvi.envs.blimp.Blimp` with +10 g at
                                          40 s (the paper's Sec. VII-C experiment)
========================================  ====================================================

Example:
    >>> import gymnasium as gym
    >>> import torchgpvi.envs
    >>> env = gym.make("torchgpvi/PaperPendulum-v0", noise_std=0.0)
"""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

from torchgpvi.envs.blimp import ACTION_GRID, Blimp, BlimpParams, blimp_step
from torchgpvi.envs.pendulum import START_STATE, PaperPendulum, PendulumParams, pendulum_step

__all__ = [
    "ACTION_GRID",
    "Blimp",
    "BlimpParams",
    "blimp_step",
    "PaperPendulum",
    "PendulumParams",
    "pendulum_step",
    "START_STATE",
    "ENV_IDS",
]

ENV_IDS: dict[str, tuple[str, dict[str, Any]]] = {
    "torchgpvi/PaperPendulum-v0": ("torchgpvi.envs.pendulum:PaperPendulum", {}),
    "torchgpvi/BlimpAltitude-v0": ("torchgpvi.envs.blimp:Blimp", {}),
    "torchgpvi/BlimpMassChange-v0": (
        "torchgpvi.envs.blimp:Blimp",
        {"mass_change": 0.010, "mass_change_time": 40.0},
    ),
}
"""Registered ids -> (entry point, default keyword arguments)."""


def _register_all() -> None:
    # Guarded: re-importing (e.g. importlib.reload) must not trigger gymnasium's
    # "overriding environment" warning.
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs))


_register_all()
