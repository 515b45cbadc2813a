"""A simulated miniature blimp in vertical motion (altitude control, paper Sec. VII-B/C).

The paper flies a real 1.8 m x 0.9 m indoor blimp with two upward-pointing propellers in a 5 m
high hall; it gives no model. This module simulates the vertical motion (up positive, altitude
``h`` in ``[0, ceiling]``) with

    (m + m_a) v_dot = (rho V - m) g + T_max a - c_d v |v| - b v,        h_dot = v,

integrated by classical RK4 with a 0.01 s step, the action held constant over each 0.5 s control
period (zero-order hold). The default constants are estimates for an ellipsoidal hull with
semi-axes 0.9 x 0.45 x 0.45 m:

* ``V = 4/3 pi 0.9 0.45^2 = 0.763 m^3`` (hull volume), ``rho = 1.204 kg/m^3`` (air at 20 C);
* ``m = 0.921 kg``: about 2.3 g heavier than the displaced air (``rho V = 0.9187 kg``), i.e.
  nearly neutral buoyancy, sinking slowly without thrust;
* ``m_a = 0.647 kg``: added mass of a 2:1 prolate spheroid moving broadside (``~0.7 rho V``);
* ``c_d = 1/2 rho C_D A = 0.46 kg/m`` with ``C_D ~ 0.6`` and ``A = pi 0.9 0.45 = 1.27 m^2``;
* ``b = 0.05 N s/m`` linear damping, ``T_max = 0.30 N`` total thrust of the two propellers.

Floor and ceiling are inelastic: ``h`` is clamped to ``[0, ceiling]`` and the velocity is set
to 0 whenever the blimp touches a bound while moving into it.

The state of the paper is ``s = (d, v)`` with ``d = h* - h`` the distance to the goal altitude
``h* = 2 m``; the reward is ``-d^2``. Sec. VII-C adds mass (loss of buoyancy) after 40 s; here
that is the ``mass_change`` option (registered as ``torchgpvi/BlimpMassChange-v0``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from torchgpvi._validation import check_in_range, check_int, check_nonnegative, check_positive
from torchgpvi.errors import InputValidationError

__all__ = ["ACTION_GRID", "BlimpParams", "Blimp", "blimp_step"]

ACTION_GRID: np.ndarray = np.linspace(-1.0, 1.0, 41)
"""The paper's discretised action set: ``[-1, 1]`` in steps of 0.05 (41 values)."""

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


@dataclass(frozen=True)
class BlimpParams:
    """Physical and numerical constants of the blimp (see the module docstring).

    The field names equal the keyword arguments of :class:`Blimp`.

    Attributes:
        volume: hull volume ``V`` (m^3).
        air_density: ``rho`` (kg / m^3).
        mass: total mass ``m`` of hull, gas and gondola (kg).
        added_mass: added (virtual) mass ``m_a`` for vertical motion (kg).
        drag_coeff: quadratic drag ``c_d`` (kg / m); force ``c_d v |v|``.
        damping: linear damping ``b`` (N s / m).
        max_thrust: thrust ``T_max`` (N) at action ``a = 1``; actions lie in ``[-1, 1]``.
        gravity: ``g`` (m / s^2).
        goal_altitude: ``h*`` (m).
        ceiling: hall height (m); the floor is at ``h = 0``.
        dt: control period (s).
        substep: RK4 integration step (s); ``dt / substep`` must be an integer.
        max_speed: velocity bound (m / s) for clipping and the observation space. The default
            1.5 m/s is about twice the terminal speed at full thrust (0.72 m/s up, 0.79 m/s
            down), so the noise-free dynamics never reach it.
    """

    volume: float = 0.763
    air_density: float = 1.204
    mass: float = 0.921
    added_mass: float = 0.647
    drag_coeff: float = 0.46
    damping: float = 0.05
    max_thrust: float = 0.30
    gravity: float = 9.81
    goal_altitude: float = 2.0
    ceiling: float = 5.0
    dt: float = 0.5
    substep: float = 0.01
    max_speed: float = 1.5

    def __post_init__(self) -> None:
        for name in ("volume", "air_density", "mass", "dt", "substep", "ceiling", "max_speed"):
            check_positive(getattr(self, name), name)
        for name in ("added_mass", "drag_coeff", "damping", "max_thrust", "gravity"):
            check_nonnegative(getattr(self, name), name)
        check_in_range(self.goal_altitude, "goal_altitude", 0.0, self.ceiling)
        n = self.dt / self.substep
        if abs(n - round(n)) > 1e-9 * n or round(n) < 1:
            raise InputValidationError(
                f"substep: dt / substep must be a positive integer, got {self.dt}/{self.substep}"
            )

    @property
    def n_substeps(self) -> int:
        """RK4 steps per control period."""
        return round(self.dt / self.substep)

    def net_lift(self, extra_mass: float = 0.0) -> float:
        """Buoyancy minus weight ``(rho V - m - extra_mass) g`` (N); negative means it sinks."""
        return (self.air_density * self.volume - self.mass - extra_mass) * self.gravity

    def terminal_velocity(self, action: float = 0.0, extra_mass: float = 0.0) -> float:
        """Closed-form steady velocity (m/s) under a constant action, ignoring floor and ceiling.

        Solves ``F = c_d v |v| + b v`` for ``v`` with ``F = net_lift + T_max a``.
        """
        f = self.net_lift(extra_mass) + self.max_thrust * action
        s = 1.0 if f >= 0 else -1.0
        if self.drag_coeff == 0.0:
            return f / self.damping if self.damping > 0 else math.copysign(math.inf, f)
        # c_d v^2 + b v - |F| = 0 for the speed in the direction of F.
        c, b = self.drag_coeff, self.damping
        return s * (-b + math.sqrt(b * b + 4.0 * c * abs(f))) / (2.0 * c)


def blimp_step(
    state: ArrayT, action: ArrayT | float, params: BlimpParams, extra_mass: float = 0.0
) -> ArrayT:
    """Noise-free, vectorised control step of the blimp in the paper's coordinates.

    Integrates ``params.n_substeps`` RK4 steps of ``params.substep`` seconds with the action held
    constant, applying the inelastic floor/ceiling after every RK4 step. Works on numpy arrays and
    on torch tensors.

    Args:
        state: ``... x 2`` array of ``(d, v)``: distance to the goal ``d = h* - h`` (m) and vertical
            velocity ``v`` (m/s, up positive).
        action: thrust command in ``[-1, 1]`` (clipped), shape ``...`` (broadcast against
            ``state[..., 0]``).
        params: the blimp's constants.
        extra_mass: mass added to the blimp (kg), e.g. the loss of buoyancy of Sec. VII-C.

    Returns:
        ``... x 2`` next state ``(d, v)``, same array type and dtype as ``state``.
    """
    p = params
    check_nonnegative(extra_mass, "extra_mass")
    if isinstance(state, torch.Tensor):
        a = torch.as_tensor(action, dtype=state.dtype, device=state.device)
        a = torch.clamp(a, -1.0, 1.0)
        h, v = p.goal_altitude - state[..., 0], state[..., 1]
        h, v = torch.broadcast_tensors(h, v * torch.ones_like(a))
        where = torch.where

        def lower(x: torch.Tensor, c: float) -> torch.Tensor:
            return torch.clamp(x, min=c)

        def upper(x: torch.Tensor, c: float) -> torch.Tensor:
            return torch.clamp(x, max=c)

    else:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        s = np.asarray(state, dtype=np.float64)
        h, v = np.broadcast_arrays(p.goal_altitude - s[..., 0], s[..., 1] * np.ones_like(a))
        where, lower, upper = np.where, np.maximum, np.minimum
    # v_dot = (force - c_d v |v| - b v) / inertia, with the constant part folded into `force`.
    inv_inertia = 1.0 / (p.mass + extra_mass + p.added_mass)
    force = (p.net_lift(extra_mass) + p.max_thrust * a) * inv_inertia
    cd, b = p.drag_coeff * inv_inertia, p.damping * inv_inertia
    dt = p.substep
    for _ in range(p.n_substeps):
        k1 = force - (cd * abs(v) + b) * v
        v2 = v + 0.5 * dt * k1
        k2 = force - (cd * abs(v2) + b) * v2
        v3 = v + 0.5 * dt * k2
        k3 = force - (cd * abs(v3) + b) * v3
        v4 = v + dt * k3
        k4 = force - (cd * abs(v4) + b) * v4
        # h_dot = v, so h's RK4 stages are v, v2, v3, v4:
        # h += dt/6 (v + 2 v2 + 2 v3 + v4) = dt v + dt^2/6 (k1 + k2 + k3).
        h = h + dt * v + (dt * dt / 6.0) * (k1 + k2 + k3)
        v = v + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        # Inelastic floor and ceiling: stop the motion into the bound.
        v = where(h <= 0.0, lower(v, 0.0), v)
        v = where(h >= p.ceiling, upper(v, 0.0), v)
        h = upper(lower(h, 0.0), p.ceiling)
    v = upper(lower(v, -p.max_speed), p.max_speed)
    d = p.goal_altitude - h
    if isinstance(state, torch.Tensor):
        return torch.stack((d, v), dim=-1)
    return np.stack((d, v), axis=-1)


class Blimp(gym.Env[np.ndarray, np.ndarray]):
    """Altitude control of the simulated blimp as a Gymnasium environment.

    Registered as ``torchgpvi/BlimpAltitude-v0`` (no mass change) and
    ``torchgpvi/BlimpMassChange-v0`` (+10 g at 40 s, Sec. VII-C).

    * Observation: ``(d, v)`` (m, m/s) with ``d = h* - h``, plus sensor noise (standard deviations
      ``sensor_noise_d`` and ``sensor_noise_v``, the paper's Kalman-filtered ultrasound estimate);
      the noisy reading is clipped to ``observation_space``
      ``[h* - ceiling, h*] x [-max_speed, max_speed]``.
    * Action: thrust command ``Box(-1, 1, (1,), float64)``; values outside are **clipped**. The
      paper's agent chooses from :data:`ACTION_GRID` (0.05 resolution); this is up to the agent.
    * Transition: :func:`blimp_step` (RK4, zero-order hold over ``dt = 0.5 s``), then Gaussian
      process noise of standard deviation ``process_noise_std`` (m/s) added to the velocity once
      per control step (gusts; then re-clipped to ``max_speed``; at a bound the velocity into the
      bound is set to 0).
    * Reward: ``-d_t^2`` of the true state **before** the step (same convention as the pendulum).
    * Episode: at rest with ``h ~ U[start_h_low, start_h_high]`` drawn from ``np_random``, unless
      ``reset(options={"state": [d, v]})`` or ``options={"h": h}`` (at rest) says otherwise;
      ``truncated`` at ``max_steps`` (default 240 steps = 120 s); ``terminated`` is always
      ``False``.
    * Mass change: with ``mass_change`` (kg) set, that mass is added from the first control step
      that starts at simulated time ``>= mass_change_time`` (s since reset). ``None`` or 0
      disables it (the default, so ``Blimp()`` is stationary).
    * ``info``: ``"true_state"`` (``(h, v)``, shape ``(2,)``), ``"time"`` (s since reset) and
      ``"extra_mass"`` (kg, in effect during the step just taken / at reset).

    Args:
        volume, air_density, mass, added_mass, drag_coeff, damping, max_thrust, gravity,
            goal_altitude, ceiling, dt, substep, max_speed: see :class:`BlimpParams`.
        process_noise_std: velocity noise per control step (m/s); 0 disables.
        sensor_noise_d: observation noise on ``d`` (m); 0 disables.
        sensor_noise_v: observation noise on ``v`` (m/s); 0 disables.
        mass_change: mass (kg) added at ``mass_change_time``; ``None`` or 0 disables.
        mass_change_time: when the mass is added (s since reset).
        max_steps: episode length in control steps.
        start_h_low: lower end of the random start altitude (m).
        start_h_high: upper end of the random start altitude (m).
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns a ``200 x 200 x 3``
            ``uint8`` frame drawn with numpy).

    Attributes:
        state_names: ``("d", "v")`` (TensorBoard tags, :mod:`torchgpvi.wrappers`).
        action_names: ``("thrust",)``.
        periodic: ``()``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 2}
    state_names: tuple[str, ...] = ("d", "v")
    action_names: tuple[str, ...] = ("thrust",)
    periodic: tuple[int, ...] = ()

    def __init__(
        self,
        volume: float = 0.763,
        air_density: float = 1.204,
        mass: float = 0.921,
        added_mass: float = 0.647,
        drag_coeff: float = 0.46,
        damping: float = 0.05,
        max_thrust: float = 0.30,
        gravity: float = 9.81,
        goal_altitude: float = 2.0,
        ceiling: float = 5.0,
        dt: float = 0.5,
        substep: float = 0.01,
        max_speed: float = 1.5,
        process_noise_std: float = 0.005,
        sensor_noise_d: float = 0.01,
        sensor_noise_v: float = 0.005,
        mass_change: float | None = None,
        mass_change_time: float = 40.0,
        max_steps: int = 240,
        start_h_low: float = 0.2,
        start_h_high: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise InputValidationError(
                f"render_mode: expected None or 'rgb_array', got {render_mode!r}"
            )
        self.params = BlimpParams(
            volume=volume,
            air_density=air_density,
            mass=mass,
            added_mass=added_mass,
            drag_coeff=drag_coeff,
            damping=damping,
            max_thrust=max_thrust,
            gravity=gravity,
            goal_altitude=goal_altitude,
            ceiling=ceiling,
            dt=dt,
            substep=substep,
            max_speed=max_speed,
        )
        self.process_noise_std = check_nonnegative(process_noise_std, "process_noise_std")
        self.sensor_noise_d = check_nonnegative(sensor_noise_d, "sensor_noise_d")
        self.sensor_noise_v = check_nonnegative(sensor_noise_v, "sensor_noise_v")
        self.mass_change = (
            None if mass_change is None else check_nonnegative(mass_change, "mass_change")
        )
        self.mass_change_time = check_nonnegative(mass_change_time, "mass_change_time")
        self.max_steps = check_int(max_steps, "max_steps", minimum=1)
        self.start_h_low = check_in_range(start_h_low, "start_h_low", 0.0, ceiling)
        self.start_h_high = check_in_range(start_h_high, "start_h_high", self.start_h_low, ceiling)
        self.render_mode = render_mode
        p = self.params
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Box(
            low=np.array([p.goal_altitude - p.ceiling, -p.max_speed]),
            high=np.array([p.goal_altitude, p.max_speed]),
            dtype=np.float64,
        )
        self._state = np.array([p.goal_altitude - self.start_h_low, 0.0])  # (d, v)
        self._steps = 0

    @property
    def state(self) -> np.ndarray:
        """The true (noise-free) state ``(d, v)`` (a copy), shape ``(2,)``."""
        return self._state.copy()

    @property
    def time(self) -> float:
        """Simulated time since reset (s)."""
        return self._steps * self.params.dt

    @property
    def extra_mass(self) -> float:
        """The mass (kg) added to the blimp at the current time (0 before the change)."""
        if not self.mass_change or self.time < self.mass_change_time - 1e-9:
            return 0.0
        return float(self.mass_change)

    def config(self) -> dict[str, Any]:
        """The constructor arguments that rebuild this environment (``Blimp(**cfg)``)."""
        return {
            **asdict(self.params),
            "process_noise_std": self.process_noise_std,
            "sensor_noise_d": self.sensor_noise_d,
            "sensor_noise_v": self.sensor_noise_v,
            "mass_change": self.mass_change,
            "mass_change_time": self.mass_change_time,
            "max_steps": self.max_steps,
            "start_h_low": self.start_h_low,
            "start_h_high": self.start_h_high,
        }

    def _observe(self) -> np.ndarray:
        obs = self._state.copy()
        if self.sensor_noise_d > 0.0 or self.sensor_noise_v > 0.0:
            obs = obs + self.np_random.normal(0.0, 1.0, size=2) * np.array(
                [self.sensor_noise_d, self.sensor_noise_v]
            )
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _info(self) -> dict[str, Any]:
        d, v = self._state
        return {
            "true_state": np.array([self.params.goal_altitude - d, v]),
            "time": self.time,
            "extra_mass": self.extra_mass,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest at a random altitude, or where ``options`` say.

        Args:
            seed: seeds ``np_random`` (start altitude and all noise).
            options: optional ``{"state": [d, v]}`` (true state, m and m/s) or ``{"h": h}``
                (altitude in m, at rest); clamped to the hall and the velocity bound.

        Returns:
            ``(observation, info)``; observation ``(2,)`` float64 ``(d, v)`` with sensor noise.
        """
        super().reset(seed=seed)
        p = self.params
        options = options or {}
        unknown = set(options) - {"state", "h"}
        if unknown:
            raise InputValidationError(f"options: unknown keys {sorted(unknown)}")
        if "state" in options and "h" in options:
            raise InputValidationError("options: give 'state' or 'h', not both")
        if "state" in options:
            s = np.asarray(options["state"], dtype=np.float64)
            if s.shape != (2,) or not np.all(np.isfinite(s)):
                raise InputValidationError(
                    f"options['state']: expected 2 finite numbers, got {options['state']!r}"
                )
            h, v = p.goal_altitude - s[0], s[1]
        elif "h" in options:
            h = check_in_range(options["h"], "options['h']", 0.0, p.ceiling)
            v = 0.0
        else:
            h = float(self.np_random.uniform(self.start_h_low, self.start_h_high))
            v = 0.0
        h = float(np.clip(h, 0.0, p.ceiling))
        v = float(np.clip(v, -p.max_speed, p.max_speed))
        self._state = np.array([p.goal_altitude - h, v])
        self._steps = 0
        return self._observe(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold thrust command ``action`` (shape ``(1,)`` or scalar, clipped to ``[-1, 1]``).

        Returns:
            ``(observation, r_t, terminated=False, truncated, info)`` with ``r_t = -d_t^2`` of the
            true state before the step; ``info`` also holds the applied ``"action"`` and
            ``"constrained"``: whether the true altitude ends the step at the floor or the
            ceiling (the bound then stopped the blimp, whatever the thrust: not the free
            dynamics; the agent keeps such a transition out of GP^d, see
            :meth:`~torchgpvi.OnlineValueIteration.observe`; lifting off a bound is free).
        """
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a[0]):
            raise InputValidationError(f"action: expected one finite command, got {action!r}")
        u = float(np.clip(a[0], -1.0, 1.0))
        p = self.params
        reward = -float(self._state[0] ** 2)
        extra = self.extra_mass
        d, v = blimp_step(self._state, u, p, extra_mass=extra)
        if self.process_noise_std > 0.0:
            v = float(
                np.clip(
                    v + self.np_random.normal(0.0, self.process_noise_std),
                    -p.max_speed,
                    p.max_speed,
                )
            )
            h = p.goal_altitude - d
            if (h <= 0.0 and v < 0.0) or (h >= p.ceiling and v > 0.0):
                v = 0.0
        self._state = np.array([d, v], dtype=np.float64)
        self._steps += 1
        info = self._info()
        info["extra_mass"] = extra
        info["action"] = u
        h1 = p.goal_altitude - float(d)
        info["constrained"] = bool(h1 <= 0.0 or h1 >= p.ceiling)
        truncated = self._steps >= self.max_steps
        return self._observe(), reward, False, truncated, info

    def render(self) -> np.ndarray | None:
        """The blimp's true altitude as an ``H x W x 3`` ``uint8`` frame
        (``render_mode="rgb_array"``; ``None`` otherwise)."""
        if self.render_mode != "rgb_array":
            return None
        from torchgpvi.envs.render import blimp_frame

        p = self.params
        return blimp_frame(p.goal_altitude - float(self._state[0]), p.goal_altitude, p.ceiling)
