"""The paper's under-powered inverted pendulum (Rottmann & Burgard 2009, Sec. VII-A, eqs. 10-11).

The angle ``phi`` is measured from the upright position (``phi = 0`` is the goal, ``phi = -pi``
hanging down). The continuous dynamics (eq. 10) are

    phi_dd = (-mu * phi_d + m * g * l * sin(phi) + a) / (m * l**2),

and the paper discretises them with the explicit second-order update (eq. 11)

    phi'   = phi + dt * phi_d + dt**2 / 2 * phi_dd,
    phi_d' = phi_d + dt * phi_dd,

at 10 Hz, adding white noise (``sigma = 0.01``) to both state coordinates. Episodes last 5 s
(50 steps), start at ``[-pi, 0]`` and the immediate reward is ``-(phi**2 + phi_d**2)``.

With ``|a| <= 5 Nm < m g l = 9.81 Nm`` the pendulum cannot be lifted directly: it must first swing
away from the goal to gain momentum.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from torchgpvi._validation import check_int, check_nonnegative, check_positive
from torchgpvi.errors import InputValidationError
from torchgpvi.utils import wrap_angle

__all__ = ["PendulumParams", "PaperPendulum", "pendulum_step", "wrap_angle_np", "START_STATE"]

START_STATE: np.ndarray = np.array([-math.pi, 0.0])
"""The paper's start state ``[phi, phi_d] = [-pi, 0]`` (rad, rad/s), hanging down at rest."""

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def wrap_angle_np(x: np.ndarray) -> np.ndarray:
    """Wrap angles (rad, any shape) into ``[-pi, pi)``; the numpy twin of :func:`wrap_angle`.

    Up to floating-point rounding: an input a hair below ``-pi`` may map to exactly ``+pi``.
    """
    return np.remainder(np.asarray(x, dtype=np.float64) + math.pi, 2 * math.pi) - math.pi


@dataclass(frozen=True)
class PendulumParams:
    """Physical and numerical constants of the pendulum (defaults: the paper's values).

    The field names equal the keyword arguments of :class:`PaperPendulum`, so
    ``PaperPendulum(**dataclasses.asdict(params))`` rebuilds an environment.

    Attributes:
        length: pendulum length ``l`` (m).
        mass: point mass ``m`` (kg).
        friction: viscous friction ``mu`` (kg m^2 / s).
        gravity: gravitational acceleration ``g`` (m / s^2).
        dt: control period ``Delta t`` (s); the paper samples at 10 Hz.
        max_torque: torque bound (N m); actions are clipped to ``[-max_torque, max_torque]``.
        max_speed: bound on ``|phi_d|`` (rad / s), or ``None`` for the invariant bound
            :attr:`speed_bound`. The velocity is clipped to it after every step.
    """

    length: float = 1.0
    mass: float = 1.0
    friction: float = 0.05
    gravity: float = 9.81
    dt: float = 0.1
    max_torque: float = 5.0
    max_speed: float | None = None

    def __post_init__(self) -> None:
        check_positive(self.length, "length")
        check_positive(self.mass, "mass")
        check_nonnegative(self.friction, "friction")
        check_nonnegative(self.gravity, "gravity")
        check_positive(self.dt, "dt")
        check_nonnegative(self.max_torque, "max_torque")
        if self.max_speed is None:
            k = self.friction * self.dt / (self.mass * self.length**2)
            if not 0.0 < k <= 1.0:
                raise InputValidationError(
                    "max_speed: must be given unless 0 < friction * dt / (mass * length**2) <= 1 "
                    f"(no invariant velocity bound otherwise; got {k})"
                )
        else:
            check_positive(self.max_speed, "max_speed")

    @property
    def inertia(self) -> float:
        """Moment of inertia ``m l^2`` (kg m^2)."""
        return self.mass * self.length**2

    @property
    def speed_bound(self) -> float:
        """The velocity bound (rad / s) used for clipping and the observation space.

        Without an explicit ``max_speed`` this is ``B = (m g l + max_torque) / mu``. Writing
        ``k = dt * mu / (m l^2)`` (``0 < k <= 1``), eq. 11 gives
        ``|phi_d'| <= (1 - k) |phi_d| + dt (m g l + max_torque) / (m l^2) = (1 - k) |phi_d| + k B``,
        so ``|phi_d| <= B`` is invariant: the noise-free dynamics never leave it from any start
        inside it, and clipping can only act on noise excursions. With the defaults
        ``B = 14.81 / 0.05 = 296.2`` rad/s (an actual swing-up stays below 5 rad/s).
        """
        if self.max_speed is not None:
            return float(self.max_speed)
        return (self.mass * self.gravity * self.length + self.max_torque) / self.friction


def pendulum_step(state: ArrayT, action: ArrayT | float, params: PendulumParams) -> ArrayT:
    """Noise-free, vectorised eq. 11 (the model behind :class:`PaperPendulum`).

    Works on numpy arrays and on torch tensors (differentiable almost everywhere), so dynamic
    programming and trajectory optimisation can share it with the environment.

    Args:
        state: ``... x 2`` array of ``[phi (rad), phi_d (rad/s)]``.
        action: torque (N m), shape ``...`` (broadcast against ``state[..., 0]``); clipped to
            ``[-max_torque, max_torque]``.
        params: the pendulum's constants.

    Returns:
        ``... x 2`` next state, same array type and dtype as ``state``, with ``phi`` wrapped into
        ``[-pi, pi)`` and ``phi_d`` clipped to ``[-speed_bound, speed_bound]``.
    """
    p = params
    vmax = p.speed_bound
    if isinstance(state, torch.Tensor):
        a = torch.as_tensor(action, dtype=state.dtype, device=state.device)
        a = torch.clamp(a, -p.max_torque, p.max_torque)
        phi, phid = state[..., 0], state[..., 1]
        acc = (-p.friction * phid + p.mass * p.gravity * p.length * torch.sin(phi) + a) / p.inertia
        phi_n = wrap_angle(phi + p.dt * phid + 0.5 * p.dt**2 * acc)
        phid_n = torch.clamp(phid + p.dt * acc, -vmax, vmax)
        return torch.stack(torch.broadcast_tensors(phi_n, phid_n), dim=-1)
    s = np.asarray(state, dtype=np.float64)
    a = np.clip(np.asarray(action, dtype=np.float64), -p.max_torque, p.max_torque)
    phi, phid = s[..., 0], s[..., 1]
    acc = (-p.friction * phid + p.mass * p.gravity * p.length * np.sin(phi) + a) / p.inertia
    phi_n = wrap_angle_np(phi + p.dt * phid + 0.5 * p.dt**2 * acc)
    phid_n = np.clip(phid + p.dt * acc, -vmax, vmax)
    return np.stack(np.broadcast_arrays(phi_n, phid_n), axis=-1)


class PaperPendulum(gym.Env[np.ndarray, np.ndarray]):
    """The paper's inverted pendulum swing-up as a Gymnasium environment.

    Registered as ``torchgpvi/PaperPendulum-v0``.

    * Observation: the full state ``[phi, phi_d]`` (rad, rad/s), float64, ``phi`` in
      ``[-pi, pi)`` and ``|phi_d| <= speed_bound`` (see :attr:`PendulumParams.speed_bound`).
    * Action: torque ``a`` (N m), ``Box(-max_torque, max_torque, (1,), float64)``. Actions outside
      the box are **clipped** to it (no error), both here and in :func:`pendulum_step`.
    * Transition: eq. 11 from the current state, then i.i.d. Gaussian noise of standard deviation
      ``noise_std`` added to both coordinates, then ``phi`` wrapped and ``phi_d`` clipped.
    * Reward: ``r_t = -(phi_t**2 + phi_d_t**2)`` of the state **before** the step, ``s_t`` (the
      paper's ``R(s)``); the step returns it together with ``s_{t+1}``.
    * Episode: starts at ``[-pi, 0]`` exactly (no noise on the start) unless
      ``reset(options={"state": [phi, phi_d]})`` says otherwise; ``truncated`` becomes ``True``
      at step ``max_steps`` (50 = 5 s); ``terminated`` is always ``False``.

    Args:
        length: ``l`` (m).
        mass: ``m`` (kg).
        friction: ``mu`` (kg m^2 / s).
        gravity: ``g`` (m / s^2).
        dt: control period (s).
        max_torque: torque bound (N m).
        max_speed: velocity bound (rad / s), ``None`` for the invariant bound.
        noise_std: standard deviation of the additive state noise (rad and rad/s); 0 disables.
        max_steps: episode length in steps.
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns a ``200 x 200 x 3``
            ``uint8`` frame drawn with numpy).

    Attributes:
        state_names: ``("phi", "phi_dot")`` (TensorBoard tags, :mod:`torchgpvi.wrappers`).
        action_names: ``("torque",)``.
        periodic: ``(0,)``: ``phi`` is an angle.

    Example:
        >>> env = PaperPendulum()
        >>> obs, info = env.reset(seed=0)
        >>> obs
        array([-3.14159265,  0.        ])
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}
    state_names: tuple[str, ...] = ("phi", "phi_dot")
    action_names: tuple[str, ...] = ("torque",)
    periodic: tuple[int, ...] = (0,)

    def __init__(
        self,
        length: float = 1.0,
        mass: float = 1.0,
        friction: float = 0.05,
        gravity: float = 9.81,
        dt: float = 0.1,
        max_torque: float = 5.0,
        max_speed: float | None = None,
        noise_std: float = 0.01,
        max_steps: int = 50,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise InputValidationError(
                f"render_mode: expected None or 'rgb_array', got {render_mode!r}"
            )
        self.params = PendulumParams(
            length=length,
            mass=mass,
            friction=friction,
            gravity=gravity,
            dt=dt,
            max_torque=max_torque,
            max_speed=max_speed,
        )
        self.noise_std = check_nonnegative(noise_std, "noise_std")
        self.max_steps = check_int(max_steps, "max_steps", minimum=1)
        self.render_mode = render_mode
        vmax = self.params.speed_bound
        self.action_space = spaces.Box(
            low=-self.params.max_torque, high=self.params.max_torque, shape=(1,), dtype=np.float64
        )
        self.observation_space = spaces.Box(
            low=np.array([-math.pi, -vmax]), high=np.array([math.pi, vmax]), dtype=np.float64
        )
        self._state = START_STATE.copy()
        self._steps = 0

    @property
    def state(self) -> np.ndarray:
        """The current state ``[phi, phi_d]`` (a copy), shape ``(2,)``."""
        return self._state.copy()

    def config(self) -> dict[str, Any]:
        """The constructor arguments that rebuild this environment (``PaperPendulum(**cfg)``)."""
        return {**asdict(self.params), "noise_std": self.noise_std, "max_steps": self.max_steps}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``[-pi, 0]`` or at ``options["state"]``.

        Args:
            seed: seeds the environment's ``np_random`` (the noise source).
            options: optional ``{"state": [phi, phi_d]}``; ``phi`` is wrapped and ``phi_d``
                clipped to the velocity bound.

        Returns:
            ``(observation, info)`` with observation ``(2,)`` float64.
        """
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"state"}
        if unknown:
            raise InputValidationError(f"options: unknown keys {sorted(unknown)}")
        if "state" in options:
            s = np.asarray(options["state"], dtype=np.float64)
            if s.shape != (2,) or not np.all(np.isfinite(s)):
                raise InputValidationError(
                    f"options['state']: expected 2 finite numbers, got {options['state']!r}"
                )
            vmax = self.params.speed_bound
            self._state = np.array([wrap_angle_np(s[0]), np.clip(s[1], -vmax, vmax)])
        else:
            self._state = START_STATE.copy()
        self._steps = 0
        return self._state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply torque ``action`` (N m, shape ``(1,)`` or scalar; clipped) for ``dt`` seconds.

        Returns:
            ``(s_{t+1}, r_t, terminated=False, truncated, info)`` with ``r_t = -|s_t|^2`` and
            ``info = {"torque": the applied (clipped) torque in N m}``.
        """
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a[0]):
            raise InputValidationError(f"action: expected one finite torque, got {action!r}")
        torque = float(np.clip(a[0], -self.params.max_torque, self.params.max_torque))
        reward = -float(self._state @ self._state)
        nxt = pendulum_step(self._state, torque, self.params)
        if self.noise_std > 0.0:
            nxt = nxt + self.np_random.normal(0.0, self.noise_std, size=2)
            vmax = self.params.speed_bound
            nxt = np.array([wrap_angle_np(nxt[0]), np.clip(nxt[1], -vmax, vmax)])
        self._state = nxt
        self._steps += 1
        truncated = self._steps >= self.max_steps
        return self._state.copy(), reward, False, truncated, {"torque": torque}

    def render(self) -> np.ndarray | None:
        """The current state as an ``H x W x 3`` ``uint8`` frame (``render_mode="rgb_array"``;
        ``None`` otherwise)."""
        if self.render_mode != "rgb_array":
            return None
        from torchgpvi.envs.render import pendulum_frame

        return pendulum_frame(float(self._state[0]))
