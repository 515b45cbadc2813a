"""Dynamic programming on the true, noise-free model: the paper's "optimal policy" baseline.

The paper reports the pendulum's optimal evaluation error (111.9) "determined using dynamic
programming based on the ODE", and compares the blimp against a DP baseline policy. This module
computes such policies by DP on a regular 2-D state grid with bilinear interpolation of the value
table (periodic in the pendulum's angle) and a fine, fixed action grid:

* **finite horizon** (``gamma=None``): minimise ``sum_{t=0}^{H-1} c(s_t)`` over ``H`` counted
  states (``s_0`` included). With the default ``objective="criterion"``, ``c`` is the paper's
  evaluation criterion (pendulum: ``phi^2``, angle only; blimp: ``d^2``), so for the pendulum with
  ``H = 50`` this is exactly the quantity :func:`~torchgpvi.evaluation.evaluate_pendulum` measures.
* **discounted infinite horizon** (``gamma`` given, ``horizon=None``): maximise
  ``sum_t gamma^t R(s_t)`` with the agent's reward (pendulum ``-(phi^2 + phi_d^2)``, blimp
  ``-d^2``), by value iteration to convergence.

The returned :class:`DPPolicy` acts by a one-step look-ahead at the *actual* (continuous) state:
``a = argmin_a J(f(s, a))`` over the action grid, with ``J`` interpolated from the table. The
finite-horizon policy is time dependent; it counts its own steps (:meth:`DPPolicy.reset` starts
an episode) or takes ``t`` explicitly in :meth:`DPPolicy.action`.

The grid and its bilinear interpolation are :class:`~torchgpvi.baselines.grid.StateGrid`
(re-exported here). Measured grid convergence for the pendulum: see
``benchmarks/dp_convergence.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np

from torchgpvi._validation import check_in_range, check_int, check_nonnegative, check_positive
from torchgpvi.baselines.grid import StateGrid
from torchgpvi.envs.blimp import ACTION_GRID, Blimp, BlimpParams, blimp_step
from torchgpvi.envs.pendulum import PaperPendulum, PendulumParams, pendulum_step
from torchgpvi.errors import InputValidationError

__all__ = [
    "StateGrid",
    "DPProblem",
    "DPInfo",
    "DPPolicy",
    "solve_dp",
    "pendulum_problem",
    "blimp_problem",
]

Objective = Literal["criterion", "reward"]

#: Default grids (``n_1 x n_2`` states, number of actions) per environment and problem kind,
#: chosen from the measured grid convergence (``benchmarks/dp_convergence.py``).
PENDULUM_FINITE_GRID: tuple[int, int, int] = (151, 151, 21)
PENDULUM_DISCOUNTED_GRID: tuple[int, int, int] = (151, 151, 21)
BLIMP_GRID: tuple[int, int, int] = (101, 101, 41)

#: Transition tables larger than this (states x actions) are recomputed at every sweep instead of
#: cached (each cached transition costs 48 bytes: four int32 indices, four float64 weights).
_CACHE_LIMIT = 4_000_000


@dataclass(frozen=True)
class DPProblem:
    """A deterministic control problem on a 2-D grid.

    Attributes:
        grid: the state grid.
        actions: ``n_a`` candidate actions (ascending; ties resolve to the first).
        step: noise-free model ``f(state ... x 2, action ...) -> ... x 2``.
        criterion: evaluation cost ``c(state ... x 2) -> ...`` (finite-horizon default).
        reward: the agent's reward ``R(state ... x 2) -> ...`` (discounted default).
        name: a label for reports.
    """

    grid: StateGrid
    actions: np.ndarray
    step: Callable[[np.ndarray, np.ndarray], np.ndarray]
    criterion: Callable[[np.ndarray], np.ndarray]
    reward: Callable[[np.ndarray], np.ndarray]
    name: str = ""

    def stage_cost(self, objective: Objective) -> Callable[[np.ndarray], np.ndarray]:
        """The per-state cost to minimise for ``objective``."""
        if objective == "criterion":
            return self.criterion
        if objective == "reward":
            reward = self.reward
            return lambda s: -reward(s)
        raise InputValidationError(
            f"objective: expected 'criterion' or 'reward', got {objective!r}"
        )


def pendulum_problem(
    params: PendulumParams,
    *,
    grid_shape: tuple[int, int] = PENDULUM_FINITE_GRID[:2],
    n_actions: int = PENDULUM_FINITE_GRID[2],
    max_velocity: float = 8.0,
) -> DPProblem:
    """The pendulum swing-up as a :class:`DPProblem`.

    Args:
        params: pendulum constants.
        grid_shape: ``(n_phi, n_phid)``; ``phi`` is periodic on ``[-pi, pi)``.
        n_actions: torques evenly spaced on ``[-max_torque, max_torque]`` (end points included).
        max_velocity: the grid covers ``|phi_d| <= max_velocity`` (rad/s). The optimal swing-up
            stays below 4.5 rad/s; beyond the grid the value is extrapolated as a constant.
    """
    check_positive(max_velocity, "max_velocity")
    n_actions = check_int(n_actions, "n_actions", minimum=2)
    grid = StateGrid(
        lows=(-math.pi, -max_velocity),
        highs=(math.pi, max_velocity),
        shape=(int(grid_shape[0]), int(grid_shape[1])),
        periodic=(True, False),
    )
    return DPProblem(
        grid=grid,
        actions=np.linspace(-params.max_torque, params.max_torque, n_actions),
        step=lambda s, a: pendulum_step(s, a, params),
        criterion=lambda s: s[..., 0] ** 2,
        reward=lambda s: -(s[..., 0] ** 2 + s[..., 1] ** 2),
        name="pendulum",
    )


def blimp_problem(
    params: BlimpParams,
    *,
    grid_shape: tuple[int, int] = BLIMP_GRID[:2],
    actions: np.ndarray | None = None,
    max_velocity: float = 1.0,
    extra_mass: float = 0.0,
) -> DPProblem:
    """Blimp altitude control as a :class:`DPProblem` on ``(d, v)``.

    Args:
        params: blimp constants.
        grid_shape: ``(n_d, n_v)``; ``d`` covers ``[h* - ceiling, h*]`` (the whole hall).
        actions: thrust commands (default :data:`~torchgpvi.envs.blimp.ACTION_GRID`).
        max_velocity: the grid covers ``|v| <= max_velocity`` (m/s); terminal speeds at full
            thrust are 0.72 m/s up and 0.79 m/s down.
        extra_mass: mass added to the model (kg), e.g. the Sec. VII-C change.
    """
    check_positive(max_velocity, "max_velocity")
    check_nonnegative(extra_mass, "extra_mass")
    acts = ACTION_GRID.copy() if actions is None else np.sort(np.asarray(actions, dtype=np.float64))
    if acts.ndim != 1 or acts.size < 2:
        raise InputValidationError("actions: expected at least 2 actions in a 1-D array")
    grid = StateGrid(
        lows=(params.goal_altitude - params.ceiling, -max_velocity),
        highs=(params.goal_altitude, max_velocity),
        shape=(int(grid_shape[0]), int(grid_shape[1])),
    )
    return DPProblem(
        grid=grid,
        actions=acts,
        step=lambda s, a: blimp_step(s, a, params, extra_mass=extra_mass),
        criterion=lambda s: s[..., 0] ** 2,
        reward=lambda s: -(s[..., 0] ** 2),
        name="blimp",
    )


@dataclass(frozen=True)
class DPInfo:
    """Diagnostics of a DP solve.

    Attributes:
        sweeps: Bellman sweeps performed (the horizon, or value-iteration iterations).
        residual: last sup-norm change of the value table (0 for finite horizon).
        converged: ``True`` for finite horizon; for value iteration whether ``tol`` was met.
        seconds: wall-clock time of the solve (s).
    """

    sweeps: int
    residual: float
    converged: bool
    seconds: float


class DPPolicy:
    """Greedy one-step look-ahead policy on a DP cost-to-go table.

    Costs are minimised throughout; for the discounted problem ``-cost_to_go`` is the value ``V``
    of the reward. The finite-horizon policy is time dependent: call :meth:`reset` at the start of
    each episode (the evaluation helpers do) and ``__call__`` advances the step counter, or use the
    stateless :meth:`action` with an explicit ``t``.

    Args:
        problem: the solved problem.
        tables: ``K x n_1 x n_2`` cost-to-go tables. Finite horizon: ``tables[k]`` is the optimal
            cost of the last ``k`` counted states (``K = H + 1``, ``tables[0] = 0``). Discounted:
            ``K = 1``.
        horizon: ``H`` (counted states), or ``None`` for the discounted problem.
        gamma: discount factor (1 for the undiscounted finite horizon).
        objective: which stage cost was minimised.
        info: solve diagnostics.
    """

    def __init__(
        self,
        problem: DPProblem,
        tables: np.ndarray,
        *,
        horizon: int | None,
        gamma: float,
        objective: Objective,
        info: DPInfo,
    ) -> None:
        expected = 1 if horizon is None else horizon + 1
        if tables.shape != (expected, *problem.grid.shape):
            raise InputValidationError(
                f"tables: expected shape {(expected, *problem.grid.shape)}, got {tables.shape}"
            )
        self._tables = np.array(tables, dtype=np.float64)
        self._tables.flags.writeable = False
        self.problem = problem
        self.horizon = horizon
        self.gamma = gamma
        self.objective: Objective = objective
        self.info = info
        self._t = 0

    @property
    def tables(self) -> np.ndarray:
        """The read-only ``K x n_1 x n_2`` cost-to-go tables."""
        return self._tables

    @property
    def t(self) -> int:
        """The step index the next ``__call__`` acts at."""
        return self._t

    def reset(self) -> None:
        """Start a new episode (time step 0)."""
        self._t = 0

    def _table_after(self, t: int) -> np.ndarray:
        """Cost-to-go table of the state reached by the action taken at step ``t``."""
        if self.horizon is None:
            return self._tables[0]
        # After acting at t, states t+1 .. H-1 remain to be counted. At t >= H-1 none remains;
        # act on the longest table then (receding horizon).
        k = self.horizon - 1 - t
        return self._tables[k if k >= 1 else max(self.horizon - 1, 1)]

    def cost_to_go(self, state: np.ndarray, t: int = 0) -> np.ndarray:
        """Interpolated optimal cost from ``state`` (``... x 2``) at step ``t``, incl. ``c(s_t)``.

        For the finite horizon at ``t = 0`` this is the DP's prediction of the evaluation error;
        for the discounted problem it is ``-V(s)``.
        """
        s = np.asarray(state, dtype=np.float64)
        k = 0 if self.horizon is None else min(max(self.horizon - t, 0), self.horizon)
        return self.problem.grid.interpolate(self._tables[k], s)

    def action(self, state: np.ndarray, t: int = 0) -> np.ndarray:
        """Greedy action(s) at ``state`` (``... x 2``) and step ``t``; returns ``... x 1``."""
        s = np.asarray(state, dtype=np.float64)
        if s.shape[-1:] != (2,):
            raise InputValidationError(f"state: expected last dimension 2, got {s.shape}")
        acts = self.problem.actions
        nxt = self.problem.step(s[..., None, :], acts)  # ... x n_a x 2
        q = self.problem.grid.interpolate(self._table_after(t), nxt)  # ... x n_a
        return acts[np.argmin(q, axis=-1)][..., None]

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """Action ``(1,)`` for one state ``(2,)`` at the current step; advances the step."""
        a = self.action(np.asarray(state, dtype=np.float64).reshape(2), self._t)
        self._t += 1
        return a

    def __repr__(self) -> str:
        kind = f"horizon={self.horizon}" if self.horizon is not None else f"gamma={self.gamma}"
        return (
            f"DPPolicy({self.problem.name}, {kind}, objective={self.objective!r}, "
            f"grid={self.problem.grid.shape}, n_actions={self.problem.actions.size})"
        )


class _Transitions:
    """Bilinear stencils of ``f(s, a)`` for all grid states x actions, cached when small."""

    def __init__(self, problem: DPProblem) -> None:
        self.problem = problem
        self.points = problem.grid.points()
        self.n_states = self.points.shape[0]
        n_a = problem.actions.size
        self.cached = self.n_states * n_a <= _CACHE_LIMIT
        if self.cached:
            nxt = problem.step(self.points[:, None, :], problem.actions)  # S x A x 2
            index, self.weight = problem.grid.locate(nxt)  # S x A x 4
            self.index = index.astype(np.int32) if problem.grid.size < 2**31 else index

    def min_next(self, table: np.ndarray) -> np.ndarray:
        """``min_a table(f(s, a))`` for every grid state ``s``; returns ``n_states``."""
        flat = table.reshape(-1)
        if self.cached:
            return np.einsum("sak,sak->sa", flat[self.index], self.weight).min(axis=1)
        best = np.full(self.n_states, np.inf)
        for a in self.problem.actions:  # memory-bounded path for very fine grids
            nxt = self.problem.step(self.points, np.full(self.n_states, a))
            index, weight = self.problem.grid.locate(nxt)
            np.minimum(best, np.einsum("sk,sk->s", flat[index], weight), out=best)
        return best


def _solve(
    problem: DPProblem,
    *,
    horizon: int | None,
    gamma: float,
    objective: Objective,
    tol: float,
    max_iter: int,
) -> DPPolicy:
    start = time.perf_counter()
    trans = _Transitions(problem)
    shape = problem.grid.shape
    cost = problem.stage_cost(objective)(trans.points)  # n_states
    if horizon is not None:
        tables = np.zeros((horizon + 1, trans.n_states))
        tables[1] = cost
        for k in range(2, horizon + 1):
            tables[k] = cost + gamma * trans.min_next(tables[k - 1])
        info = DPInfo(horizon, 0.0, True, time.perf_counter() - start)
        return DPPolicy(
            problem,
            tables.reshape(horizon + 1, *shape),
            horizon=horizon,
            gamma=gamma,
            objective=objective,
            info=info,
        )
    # Value iteration; stop when the sup-norm error bound gamma/(1-gamma) * residual <= tol.
    j = cost / (1.0 - gamma)  # any start converges; this one is the cost of staying put forever
    residual, it, converged = math.inf, 0, False
    while it < max_iter:
        j_new = cost + gamma * trans.min_next(j)
        residual = float(np.max(np.abs(j_new - j)))
        j = j_new
        it += 1
        if residual * gamma / (1.0 - gamma) <= tol:
            converged = True
            break
    info = DPInfo(it, residual, converged, time.perf_counter() - start)
    return DPPolicy(
        problem, j.reshape(1, *shape), horizon=None, gamma=gamma, objective=objective, info=info
    )


def solve_dp(
    env: gym.Env,
    *,
    horizon: int | None = None,
    gamma: float | None = None,
    objective: Objective | None = None,
    grid_shape: tuple[int, int] | None = None,
    n_actions: int | None = None,
    max_velocity: float | None = None,
    extra_mass: float = 0.0,
    tol: float = 1e-4,
    max_iter: int = 10_000,
) -> DPPolicy:
    """Optimal policy for ``env``'s true noise-free model by DP on a grid.

    Problem kinds:

    * ``gamma=None``: undiscounted finite horizon of ``horizon`` counted states (default: the
      environment's episode length, 50 for the pendulum, 240 for the blimp), cost
      ``objective="criterion"``.
    * ``gamma`` given, ``horizon=None``: discounted infinite horizon, ``objective="reward"``,
      value iteration until the value table is within ``tol`` of its fixed point (sup norm).
    * both given: discounted finite horizon.

    Args:
        env: a :class:`~torchgpvi.envs.PaperPendulum` or :class:`~torchgpvi.envs.Blimp`
            (wrappers are looked through via ``env.unwrapped``).
        horizon: number of counted states ``H`` (see above).
        gamma: discount factor in ``(0, 1]`` (``< 1`` without a horizon).
        objective: ``"criterion"`` (evaluation cost: pendulum ``phi^2``, blimp ``d^2``) or
            ``"reward"`` (the agent's reward); default depends on the problem kind.
        grid_shape: state-grid points per axis; default: pendulum ``(151, 151)``, blimp
            ``(101, 101)``.
        n_actions: size of the action grid; default pendulum 21 torques on ``[-5, 5]``, blimp 41
            (:data:`~torchgpvi.envs.blimp.ACTION_GRID`).
        max_velocity: velocity extent of the grid (pendulum 8 rad/s, blimp 1 m/s).
        extra_mass: blimp only: mass (kg) added to the model.
        tol: value-iteration tolerance (cost units).
        max_iter: value-iteration limit.

    Returns:
        The greedy look-ahead :class:`DPPolicy` (``policy.info`` holds timings).

    Raises:
        InputValidationError: for an unsupported environment or bad arguments.

    Example:
        >>> from torchgpvi.envs import PaperPendulum
        >>> from torchgpvi.evaluation import evaluate_pendulum
        >>> policy = solve_dp(PaperPendulum())  # doctest: +SKIP  (about 1.5 s)
        >>> round(evaluate_pendulum(policy).error, 2)  # doctest: +SKIP
        112.35
    """
    base = env.unwrapped
    if not isinstance(base, (PaperPendulum, Blimp)):
        raise InputValidationError(
            f"env: expected PaperPendulum or Blimp (possibly wrapped), got {type(base).__name__}"
        )
    horizon, g, objective = _problem_kind(base.max_steps, horizon, gamma, objective)
    check_positive(tol, "tol")
    max_iter = check_int(max_iter, "max_iter", minimum=1)
    problem = _problem_of(base, horizon, grid_shape, n_actions, max_velocity, extra_mass)
    return _solve(
        problem, horizon=horizon, gamma=g, objective=objective, tol=tol, max_iter=max_iter
    )


def _problem_kind(
    max_steps: int, horizon: int | None, gamma: float | None, objective: Objective | None
) -> tuple[int | None, float, Objective]:
    """:func:`solve_dp`'s horizon, discount and objective, checked and defaulted."""
    if gamma is None:
        if horizon is None:
            horizon = max_steps
        g = 1.0
    else:
        g = check_in_range(gamma, "gamma", 0.0, 1.0, low_inclusive=False)
        if horizon is None and g >= 1.0:
            raise InputValidationError("gamma: must be < 1 for the infinite-horizon problem")
    if horizon is not None:
        horizon = check_int(horizon, "horizon", minimum=1)
    if objective is None:
        objective = "criterion" if horizon is not None else "reward"
    if objective not in ("criterion", "reward"):
        raise InputValidationError(
            f"objective: expected 'criterion' or 'reward', got {objective!r}"
        )
    return horizon, g, objective


def _problem_of(
    base: PaperPendulum | Blimp,
    horizon: int | None,
    grid_shape: tuple[int, int] | None,
    n_actions: int | None,
    max_velocity: float | None,
    extra_mass: float,
) -> DPProblem:
    """The :class:`DPProblem` of ``base`` with :func:`solve_dp`'s grid defaults."""
    if isinstance(base, PaperPendulum):
        if extra_mass:
            raise InputValidationError("extra_mass: only meaningful for the blimp")
        default = PENDULUM_FINITE_GRID if horizon is not None else PENDULUM_DISCOUNTED_GRID
        return pendulum_problem(
            base.params,
            grid_shape=tuple(grid_shape) if grid_shape is not None else default[:2],
            n_actions=n_actions if n_actions is not None else default[2],
            max_velocity=max_velocity if max_velocity is not None else 8.0,
        )
    actions = (
        None
        if n_actions is None
        else np.linspace(-1.0, 1.0, check_int(n_actions, "n_actions", minimum=2))
    )
    return blimp_problem(
        base.params,
        grid_shape=tuple(grid_shape) if grid_shape is not None else BLIMP_GRID[:2],
        actions=actions,
        max_velocity=max_velocity if max_velocity is not None else 1.0,
        extra_mass=extra_mass,
    )
