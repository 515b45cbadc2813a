"""torchgpvi: online value iteration with Gaussian processes (Rottmann & Burgard, ICRA 2009).

The public names, importable from the package itself::

    from torchgpvi import OnlineValueIteration, GaussianProcess, OnlineGP
    from torchgpvi import QuadraticReward, SaturatingReward
    from torchgpvi import AgentConfig, ActionConfig, DynamicsConfig, ValueConfig
    from torchgpvi import TrainingConfig, GuardConfig

``import torchgpvi`` registers the Gymnasium ids of :mod:`torchgpvi.envs`
(``torchgpvi/PaperPendulum-v0``, ``torchgpvi/BlimpAltitude-v0``,
``torchgpvi/BlimpMassChange-v0``). The agent, the GP layer, the rewards and the configs are
imported on first use (PEP 562), so ``import torchgpvi`` costs torch and gymnasium, not GPyTorch;
matplotlib is never imported here.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from torchgpvi import envs, errors, settings  # envs: registers the Gymnasium ids

__version__ = "0.4.0"

_LAZY: dict[str, str] = {
    "OnlineValueIteration": "torchgpvi.agent",
    "GaussianProcess": "torchgpvi.gp",
    "OnlineGP": "torchgpvi.gp",
    "QuadraticReward": "torchgpvi.rewards",
    "SaturatingReward": "torchgpvi.rewards",
    "Reward": "torchgpvi.rewards",
    "LearnedReward": "torchgpvi.learned_reward",
    "RewardConfig": "torchgpvi.config",
    "AgentConfig": "torchgpvi.config",
    "ActionConfig": "torchgpvi.config",
    "DynamicsConfig": "torchgpvi.config",
    "ValueConfig": "torchgpvi.config",
    "TrainingConfig": "torchgpvi.config",
    "GuardConfig": "torchgpvi.config",
    "SupportSetConfig": "torchgpvi.config",
}

__all__ = [
    "ActionConfig",
    "AgentConfig",
    "DynamicsConfig",
    "GaussianProcess",
    "GuardConfig",
    "LearnedReward",
    "OnlineGP",
    "OnlineValueIteration",
    "QuadraticReward",
    "Reward",
    "RewardConfig",
    "SaturatingReward",
    "SupportSetConfig",
    "TrainingConfig",
    "ValueConfig",
    "__version__",
    "envs",
    "errors",
    "settings",
]

if TYPE_CHECKING:
    from torchgpvi.agent import OnlineValueIteration
    from torchgpvi.config import (
        ActionConfig,
        AgentConfig,
        DynamicsConfig,
        GuardConfig,
        RewardConfig,
        SupportSetConfig,
        TrainingConfig,
        ValueConfig,
    )
    from torchgpvi.gp import GaussianProcess, OnlineGP
    from torchgpvi.learned_reward import LearnedReward
    from torchgpvi.rewards import QuadraticReward, Reward, SaturatingReward


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'torchgpvi' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
