"""Observation adapters as Gymnasium ``ObservationWrapper``\\ s: the observation becomes the state.

The agent models the state ``s`` (``d``) it observes; where an environment observes something
else, wrap it, and the wrapped env's observation is the agent's state everywhere (``learn``,
``predict``, ``rollout``):

* :class:`CosSinToAngle` turns ``(cos th, sin th, rest...)`` into ``(th, rest...)`` with ``th``
  marked periodic (Gymnasium's ``Pendulum-v1``, ``Acrobot``-like observations);
* :class:`ScaleObservation` maps a bounded observation box affinely onto ``[-1, 1]^d``, so one
  distance threshold ``nu`` fits every coordinate (``MountainCarContinuous-v0``: position in
  ``[-1.2, 0.6]``, velocity in ``[-0.07, 0.07]``).

Each wrapper sets two attributes that :meth:`~torchgpvi.OnlineValueIteration.from_env` and the
TensorBoard tags read (through ``env.get_wrapper_attr``): ``periodic`` (indices of angle
coordinates) and ``state_names`` (one short name per coordinate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torchgpvi.errors import InputValidationError

__all__ = ["CosSinToAngle", "ScaleObservation", "env_attr"]


def env_attr(env: gym.Env, name: str, default: Any = None) -> Any:
    """``env``'s attribute ``name`` looked up through its wrappers, or ``default``."""
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        return default


def _box(env: gym.Env, name: str = "env") -> spaces.Box:
    space = env.observation_space
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise InputValidationError(f"{name}: expected a flat Box observation space, got {space!r}")
    return space


class CosSinToAngle(gym.ObservationWrapper):
    """``(cos th, sin th, x...)`` -> ``(th, x...)`` with ``th = atan2(sin, cos)`` in ``[-pi, pi]``.

    Args:
        env: an env with a flat ``Box`` observation of ``D >= 2`` coordinates.
        cos_index, sin_index: where ``cos th`` and ``sin th`` are (default 0 and 1).
        name: the angle's name in :attr:`state_names` (default ``"theta"``).

    The new observation has ``D - 1`` coordinates: the angle first, then the other coordinates in
    their order; the angle is listed in :attr:`periodic`. The box is ``[-pi, pi]`` for the angle
    and the env's bounds for the rest.

    Raises:
        InputValidationError: naming ``env``, ``cos_index`` or ``sin_index``.
    """

    def __init__(
        self, env: gym.Env, cos_index: int = 0, sin_index: int = 1, name: str = "theta"
    ) -> None:
        super().__init__(env)
        box = _box(env)
        dim = box.shape[0]
        if dim < 2:
            raise InputValidationError(f"env: needs at least 2 observed coordinates, got {dim}")
        for arg, idx in (("cos_index", cos_index), ("sin_index", sin_index)):
            if not isinstance(idx, int) or not 0 <= idx < dim:
                raise InputValidationError(f"{arg}: expected an index in [0, {dim}), got {idx!r}")
        if cos_index == sin_index:
            raise InputValidationError("sin_index: must differ from cos_index")
        self._cos, self._sin = cos_index, sin_index
        self._rest = [i for i in range(dim) if i not in (cos_index, sin_index)]
        low = np.concatenate([[-math.pi], np.asarray(box.low, dtype=np.float64)[self._rest]])
        high = np.concatenate([[math.pi], np.asarray(box.high, dtype=np.float64)[self._rest]])
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float64)
        inner = env_attr(env, "state_names")
        rest = (
            [inner[i] for i in self._rest]
            if inner is not None and len(inner) == dim
            else [f"x{i}" for i in self._rest]
        )
        if inner is None and dim == 3:
            rest = [f"{name}_dot"]  # the usual (cos, sin, angular velocity)
        self.state_names: tuple[str, ...] = (name, *rest)
        self.periodic: tuple[int, ...] = (0,)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """``D`` observation -> ``D - 1`` state (float64)."""
        o = np.asarray(observation, dtype=np.float64)
        angle = math.atan2(float(o[self._sin]), float(o[self._cos]))
        return np.concatenate([[angle], o[self._rest]])


class ScaleObservation(gym.ObservationWrapper):
    """Map a bounded observation box affinely onto ``[-1, 1]^d`` (``x -> 2 (x - low) / (high -
    low) - 1``).

    Args:
        env: an env with a flat, bounded ``Box`` observation space.

    :attr:`scale` and :attr:`low` give the map (``to_state`` / ``from_state`` convert points,
    e.g. a goal position for a reward). ``state_names`` and ``periodic`` pass through (a periodic
    coordinate's period is no longer ``2 pi`` after scaling, so an env with angles raises).

    Raises:
        InputValidationError: naming ``env`` (unbounded box, or angle coordinates).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        box = _box(env)
        if not box.is_bounded("both"):
            raise InputValidationError("env: ScaleObservation needs a bounded observation box")
        if env_attr(env, "periodic", ()):
            raise InputValidationError(
                "env: has angle coordinates; scaling would change their period"
            )
        self.low = np.asarray(box.low, dtype=np.float64)
        self.scale = np.asarray(box.high, dtype=np.float64) - self.low
        d = box.shape[0]
        self.observation_space = spaces.Box(-np.ones(d), np.ones(d), dtype=np.float64)
        names = env_attr(env, "state_names")
        if names is not None:
            self.state_names: tuple[str, ...] = tuple(names)

    def to_state(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """A point of the env's observation box (``d``) in the scaled coordinates."""
        return 2.0 * (np.asarray(x, dtype=np.float64) - self.low) / self.scale - 1.0

    def from_state(self, s: Sequence[float] | np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_state`."""
        return self.low + (np.asarray(s, dtype=np.float64) + 1.0) * self.scale / 2.0

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """``d`` observation -> ``d`` scaled state (float64)."""
        return self.to_state(observation)
