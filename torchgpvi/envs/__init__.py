"""Gymnasium environments of the paper, registered by id when this package is imported.

* ``torchgpvi/PaperPendulum-v0``: :class:`~torchgpvi.envs.pendulum.PaperPendulum`;
* ``torchgpvi/BlimpAltitude-v0``: :class:`~torchgpvi.envs.blimp.Blimp`, no mass change;
* ``torchgpvi/BlimpMassChange-v0``: :class:`~torchgpvi.envs.blimp.Blimp` with +10 g at 40 s
  (the paper's Sec. VII-C experiment).

Each spec carries ``max_episode_steps`` (the env's own ``max_steps`` default: 50 for the
pendulum, 240 for the blimp), and every env renders with ``render_mode="rgb_array"``. The ids
are registered by ``import torchgpvi``; ``gym.make("torchgpvi:torchgpvi/PaperPendulum-v0")``
imports the package itself.

Example:
    >>> import gymnasium as gym
    >>> import torchgpvi
    >>> env = gym.make("torchgpvi/PaperPendulum-v0", noise_std=0.0, render_mode="rgb_array")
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

ENV_IDS: dict[str, tuple[str, dict[str, Any], int]] = {
    "torchgpvi/PaperPendulum-v0": ("torchgpvi.envs.pendulum:PaperPendulum", {}, 50),
    "torchgpvi/BlimpAltitude-v0": ("torchgpvi.envs.blimp:Blimp", {}, 240),
    "torchgpvi/BlimpMassChange-v0": (
        "torchgpvi.envs.blimp:Blimp",
        {"mass_change": 0.010, "mass_change_time": 40.0},
        240,
    ),
}
"""Registered ids -> (entry point, default keyword arguments, ``max_episode_steps``)."""


def _register_all() -> None:
    # Guarded: re-importing (e.g. importlib.reload) must not trigger gymnasium's
    # "overriding environment" warning.
    for env_id, (entry_point, kwargs, steps) in ENV_IDS.items():
        if env_id not in registry:
            register(
                id=env_id, entry_point=entry_point, kwargs=dict(kwargs), max_episode_steps=steps
            )


_register_all()
