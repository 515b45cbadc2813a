"""Grid convergence of the DP baseline on the paper's pendulum (prints tables).

For the 50-step problem whose cost is the paper's evaluation criterion (``sum phi_t^2`` over
``s_0 .. s_49``), the table lists, per state grid and action grid, the solve time, the DP's own
prediction ``J(s_0)`` and the evaluation error of the greedy DP policy (``evaluate_pendulum``).
Two independent checks follow: a local trajectory optimisation (L-BFGS-B over the 49 torques,
started from the finest DP run; needs scipy) and a brute-force search over bang-bang torque
sequences with at most four switches. The last table does the same for the discounted problem
(``gamma = 0.97``, reward ``-(phi^2 + phi_d^2)``), whose policy is scored with the same criterion;
its column "achieved" is the discounted cost ``sum_t 0.97^t (phi_t^2 + phi_d_t^2)`` the policy
really attains over 400 noise-free steps (lower is better; it tells the best discounted policy).

Usage::

    python benchmarks/dp_convergence.py            # about 1 minute on 2 cores
    python benchmarks/dp_convergence.py --quick    # about 15 s
    python benchmarks/dp_convergence.py --full     # adds 601^2 and 801^2 grids (~10 min)
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from torchgpvi.baselines.dp import solve_dp
from torchgpvi.envs import PaperPendulum, pendulum_step
from torchgpvi.evaluation import evaluate_pendulum
from torchgpvi.rollout import rollout


@dataclass(frozen=True)
class Row:
    """One DP run."""

    grid: tuple[int, int]
    n_actions: int
    max_velocity: float
    seconds: float
    predicted: float
    error: float
    sweeps: int
    achieved: float | None = None


def run_dp(env: PaperPendulum, n: int, n_actions: int, vmax: float, gamma: float | None) -> Row:
    policy = solve_dp(env, gamma=gamma, grid_shape=(n, n), n_actions=n_actions, max_velocity=vmax)
    res = evaluate_pendulum(policy, env)
    start = np.array([-math.pi, 0.0])
    achieved = None
    if gamma is not None:
        # The discounted cost the policy actually achieves (400 noise-free steps, gamma^400 ~ 5e-6).
        env400 = PaperPendulum(noise_std=0.0, max_steps=400)
        long = rollout(env400, policy, max_steps=400, options={"state": start})
        achieved = float(np.sum(gamma ** np.arange(400) * -long.rewards))
    return Row(
        grid=(n, n),
        n_actions=n_actions,
        max_velocity=vmax,
        seconds=policy.info.seconds,
        predicted=float(policy.cost_to_go(start)),
        error=res.error,
        sweeps=policy.info.sweeps,
        achieved=achieved,
    )


def print_table(title: str, rows: list[Row], reference: float, predicted_label: str) -> None:
    print(f"\n{title}")
    head = (
        f"{'grid':>9} {'actions':>7} {'|v|max':>6} {'time/s':>7} {'sweeps':>6} "
        f"{predicted_label:>10} {'eval error':>10} {'vs ref':>8}"
    )
    if rows and rows[0].achieved is not None:
        head += f" {'achieved':>9}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r.grid[0]:>4}x{r.grid[1]:<4} {r.n_actions:>7} {r.max_velocity:>6.1f} "
            f"{r.seconds:>7.2f} {r.sweeps:>6} {r.predicted:>10.3f} {r.error:>10.3f} "
            f"{100 * (r.error / reference - 1):>+7.3f}%"
            + (f" {r.achieved:>9.3f}" if r.achieved is not None else "")
        )


def criterion_of_actions(env: PaperPendulum, actions: torch.Tensor) -> torch.Tensor:
    """``sum_{t=0}^{49} phi_t^2`` of the noise-free run under the torques ``a_0 .. a_48``."""
    s = torch.tensor([-math.pi, 0.0], dtype=torch.float64)
    total = s[0] ** 2
    for a in actions:
        s = pendulum_step(s, a, env.params)
        total = total + s[0] ** 2
    return total


def refine_open_loop(env: PaperPendulum, actions: np.ndarray) -> float | None:
    """Local L-BFGS-B refinement of an action sequence; ``None`` without scipy."""
    try:
        from scipy.optimize import minimize
    except ImportError:  # pragma: no cover - scipy comes with gpytorch
        return None
    bound = env.params.max_torque

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        a = torch.tensor(x, requires_grad=True)
        c = criterion_of_actions(env, a)
        c.backward()
        return float(c.detach()), a.grad.numpy().copy()

    res = minimize(
        fun,
        np.clip(actions, -bound, bound),
        jac=True,
        method="L-BFGS-B",
        bounds=[(-bound, bound)] * len(actions),
        options={"maxiter": 20000, "maxfun": 100000, "ftol": 1e-15, "gtol": 1e-10},
    )
    return float(res.fun)


def best_bang_bang(env: PaperPendulum, max_switches: int = 4) -> tuple[float, tuple[int, ...]]:
    """Best ``+-max_torque`` sequence (first torque positive, by symmetry) with few switches."""
    n = env.max_steps - 1
    p = env.params
    best: tuple[float, tuple[int, ...]] = (math.inf, ())
    for k in range(max_switches + 1):
        listed = list(itertools.combinations(range(1, n), k))
        combos = np.array(listed, dtype=np.int64).reshape(len(listed), k)
        # sign flips at every switch index: sign_t = (-1)^(number of switches <= t)
        flips = (np.arange(n)[None, None, :] >= combos[:, :, None]).sum(axis=1)
        actions = p.max_torque * (1 - 2 * (flips % 2)).astype(np.float64)
        s = np.tile([-math.pi, 0.0], (len(actions), 1))
        cost = s[:, 0] ** 2
        for t in range(n):
            s = pendulum_step(s, actions[:, t], p)
            cost = cost + s[:, 0] ** 2
        i = int(np.argmin(cost))
        if cost[i] < best[0]:
            best = (float(cost[i]), tuple(int(c) for c in combos[i]))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="coarse grids only")
    mode.add_argument("--full", action="store_true", help="add 601^2 and 801^2 grids")
    args = parser.parse_args()

    env = PaperPendulum()
    if args.quick:
        sizes, discounted_sizes = [26, 51, 101, 151], [51, 101]
    elif args.full:
        sizes, discounted_sizes = (
            [26, 51, 101, 151, 201, 301, 401, 601, 801],
            [101, 201, 301, 401, 601],
        )
    else:
        sizes, discounted_sizes = [26, 51, 101, 151, 201, 301, 401], [101, 151, 201, 301, 401]

    rows = [run_dp(env, n, 21, 8.0, None) for n in sizes]
    n_ref = 201 if 201 in sizes else sizes[-1]
    rows += [run_dp(env, n_ref, na, 8.0, None) for na in (11, 41, 81)]
    rows += [run_dp(env, n_ref, 21, vm, None) for vm in (6.0, 12.0)]
    finest = max(rows[: len(sizes)], key=lambda r: r.grid[0])
    print_table(
        "Finite horizon (50 counted states), cost = sum phi_t^2; reference: the finest grid "
        f"{finest.grid[0]}^2 x {finest.n_actions} actions",
        rows,
        finest.error,
        "J(s_0)",
    )

    t0 = time.perf_counter()
    fine_policy = solve_dp(env, grid_shape=finest.grid, n_actions=finest.n_actions)
    run = evaluate_pendulum(fine_policy, env)
    refined = refine_open_loop(env, run.actions[:-1, 0])
    if refined is not None:
        print(
            f"\nL-BFGS-B on the 49 torques from the {finest.grid[0]}^2 DP run: {refined:.4f} "
            f"(DP {run.error:.4f}; {time.perf_counter() - t0:.1f} s)"
        )
    t0 = time.perf_counter()
    bb_cost, bb_switch = best_bang_bang(env)
    print(
        f"Best pure bang-bang sequence with <= 4 switches: {bb_cost:.3f} (switch at steps "
        f"{list(bb_switch)}; {time.perf_counter() - t0:.1f} s)"
    )
    print(f"Paper (Fig. 1): 111.9; optimum here: {min(finest.error, refined or math.inf):.3f}")

    drows = [run_dp(env, n, 21, 8.0, 0.97) for n in discounted_sizes]
    print_table(
        "Discounted (gamma = 0.97), reward -(phi^2 + phi_d^2), scored with sum phi_t^2; "
        f"reference: the finite-horizon optimum {finest.error:.3f}",
        drows,
        finest.error,
        "-V(s_0)",
    )


if __name__ == "__main__":
    main()
