"""The agent's boundary: states and actions checked once, where they enter.

:class:`InputChecks` validates what a user, a loop or a learner hands the agent. The control
loop's case (a floating numpy vector of the right size) is checked in numpy, with no tensor
operation and no host sync; anything else goes through the general path
(:func:`torchgpvi._validation.as_tensor`), which syncs once. A bad value is rejected by name
before anything changes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchgpvi import _validation as V
from torchgpvi.config import AgentConfig
from torchgpvi.errors import InputValidationError
from torchgpvi.utils import wrap_periodic

__all__ = ["STATE_LIMIT_ABS", "STATE_LIMIT_WIDTHS", "InputChecks"]

_NUMPY_DTYPES = {torch.float64: np.float64, torch.float32: np.float32}

STATE_LIMIT_WIDTHS = 100.0
"""A state coordinate more than this many widths of the state box outside the box is rejected
(``state`` / ``next_state`` by name): finite but absurd (a sensor glitch, ``1e200``), it would
overflow the kernels and the reward, and poison both GPs."""
STATE_LIMIT_ABS = 1e6
"""Without a state box, the largest ``|coordinate|`` accepted."""


def state_limits(cfg: AgentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The ``d`` bounds beyond which a state is absurd (:data:`STATE_LIMIT_WIDTHS`)."""
    if cfg.state_low is None:
        lim = np.full(cfg.state_dim, STATE_LIMIT_ABS)
        return -lim, lim
    low, high = np.asarray(cfg.state_low), np.asarray(cfg.state_high)
    width = STATE_LIMIT_WIDTHS * (high - low)
    return low - width, high + width


class InputChecks:
    """States (``d``) and actions (``da``) of one agent, validated at the boundary.

    Args:
        cfg: the agent's configuration (sizes, the state box, the action bounds, the angles).
    """

    def __init__(self, cfg: AgentConfig) -> None:
        self.config = cfg
        self.limits = state_limits(cfg)
        self.box = (np.asarray(cfg.actions.low), np.asarray(cfg.actions.high))

    # ------------------------------------------------------------ numpy
    @staticmethod
    def numpy_input(x: object, size: int, dtype: torch.dtype) -> np.ndarray | None:
        """``x`` as a fresh array of ``dtype`` if it is the control loop's case (a floating
        numpy vector of ``size``); ``None`` for anything else (the general path checks it)."""
        np_dtype = _NUMPY_DTYPES.get(dtype)
        if np_dtype is None or not isinstance(x, np.ndarray) or x.shape != (size,):
            return None
        if x.dtype.kind != "f":
            return None
        return x.astype(np_dtype, copy=True)

    def check_magnitude(self, arr: np.ndarray, name: str) -> None:
        """Raise naming ``name`` if a coordinate of the ``d`` state ``arr`` is absurd."""
        low, high = self.limits
        bad = (arr < low) | (arr > high)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputValidationError(
                f"{name}: coordinate {i} = {arr[i]:.6g} is outside [{low[i]:.6g}, "
                f"{high[i]:.6g}] ({STATE_LIMIT_WIDTHS:g} widths of the state box around it, or "
                f"|x| <= {STATE_LIMIT_ABS:g} without one): not a state of this system"
            )

    def state_np(self, s: object, name: str, dtype: torch.dtype) -> np.ndarray | None:
        """The numpy case of :meth:`state`, checked in numpy (not wrapped); ``None``: not it."""
        arr = self.numpy_input(s, self.config.state_dim, dtype)
        if arr is not None:
            if not np.isfinite(arr).all():
                raise InputValidationError(f"{name}: contains NaN or inf")
            self.check_magnitude(arr, name)
        return arr

    def action_np(self, a: object, name: str, dtype: torch.dtype) -> np.ndarray | None:
        """The numpy case of :meth:`action`, checked and clipped in numpy; ``None``: not it."""
        arr = self.numpy_input(a, self.config.action_dim, dtype)
        if arr is None:
            return None
        low, high = self.box
        tol = 1e-9 * (high - low)
        if not np.isfinite(arr).all():
            raise InputValidationError(f"{name}: contains NaN or inf")
        if ((arr < low - tol) | (arr > high + tol)).any():
            raise InputValidationError(
                f"{name}: {arr.tolist()} outside the bounds "
                f"[{self.config.actions.low}, {self.config.actions.high}]"
            )
        return np.clip(arr, low, high).astype(arr.dtype)

    # ----------------------------------------------------------- tensors
    def state(self, s: object, name: str, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A ``d`` state as a tensor of ``dtype`` on ``device``, angles wrapped."""
        arr = self.state_np(s, name, dtype)
        if arr is not None:
            t = torch.from_numpy(arr).to(device)
        else:
            t = V.as_tensor(s, name, dtype=dtype, device=device)
            if t.shape != (self.config.state_dim,):
                raise InputValidationError(
                    f"{name}: expected shape ({self.config.state_dim},), got {tuple(t.shape)}"
                )
            low, high = (torch.as_tensor(b, dtype=t.dtype, device=t.device) for b in self.limits)
            if bool(((t < low) | (t > high)).any()):  # the general path: one sync
                self.check_magnitude(t.detach().cpu().double().numpy(), name)
        return wrap_periodic(t, self.config.periodic)

    def action(self, a: object, name: str, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        """A ``da`` action as a tensor like the bounds ``low``, ``high`` (``da``), clipped
        onto them (within a tolerance of ``1e-9`` of the range)."""
        arr = self.action_np(a, name, low.dtype)
        if arr is not None:
            return torch.from_numpy(arr).to(low.device)
        t = V.as_tensor(a, name, dtype=low.dtype, device=low.device)
        if t.ndim == 0 and self.config.action_dim == 1:
            t = t.reshape(1)
        if t.shape != (self.config.action_dim,):
            raise InputValidationError(
                f"{name}: expected shape ({self.config.action_dim},), got {tuple(t.shape)}"
            )
        tol = 1e-9 * (high - low)
        if bool(((t < low - tol) | (t > high + tol)).any()):
            raise InputValidationError(
                f"{name}: {t.tolist()} outside the bounds "
                f"[{self.config.actions.low}, {self.config.actions.high}]"
            )
        return t.clamp(low, high)

    def transition_np(self, state: Any, action: Any, next_state: Any, dtype: torch.dtype) -> Any:
        """``(s, a, s1)`` checked in numpy if all three are the control loop's case (no tensor,
        no host sync), else ``None``."""
        fast = (
            self.state_np(state, "state", dtype),
            self.action_np(action, "action", dtype),
            self.state_np(next_state, "next_state", dtype),
        )
        return fast if all(x is not None for x in fast) else None
