"""The GPDP-style baseline of the paper's Fig. 1: value iteration on GP models fitted offline.

As the paper used it: ``n_states`` states sampled uniformly at random in the operating range, one
transition observed from each under a uniformly random action (resetting the environment to
arbitrary states: GPDP's advantage over an online learner), the GP models fitted offline, value
iteration to convergence on those states with the *same* backup as the online agent (eq. 8), and
the greedy policy evaluated.

:func:`solve_gpdp` is the method for any environment; :func:`run_gpdp` is Fig. 1's GPDP on the
paper's pendulum (the agent of :func:`~torchgpvi.presets.gpdp_agent`, evaluated by
:func:`~torchgpvi.evaluation.evaluate_pendulum`), :func:`run_gpdp_seeds` runs it over seeds and
:func:`summarize_gpdp` gives the median and quartiles.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from torchgpvi._parallel import check_seeds, parallel_map
from torchgpvi._validation import check_int, check_positive
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.config import uniform_states
from torchgpvi.errors import InputValidationError
from torchgpvi.gp.trainer import HyperparameterTrainer
from torchgpvi.statistics import episode_quartiles

__all__ = [
    "GPDPResult",
    "GPDPRun",
    "GPDPSummary",
    "gpdp_results",
    "run_gpdp",
    "run_gpdp_seeds",
    "solve_gpdp",
    "summarize_gpdp",
]


@dataclass
class GPDPResult:
    """The fitted agent (its greedy ``act(s, explore=False)`` is the GPDP policy) and the
    largest target change of the last sweep (convergence).

    Attributes:
        agent: the agent holding GP^d and GP^v.
        sweeps: value-iteration sweeps run.
        last_change: the largest target change of the last sweep, relative to the largest
            ``|target|`` before it.
        error_bound: ``gamma / (1 - gamma) x last_change``: for a contracting backup, how far
            (relative) the targets can still be from the fixed point. A change per sweep of
            1e-3 at ``gamma = 0.995`` still allows 20 %.
    """

    agent: OnlineValueIteration
    sweeps: int
    last_change: float
    error_bound: float = math.inf

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return self.agent.act(state, explore=False)


def solve_gpdp(
    env: gym.Env,
    make_agent: Callable[[np.ndarray], OnlineValueIteration],
    *,
    state_low: np.ndarray,
    state_high: np.ndarray,
    n_states: int = 400,
    seed: int = 0,
    max_sweeps: int = 300,
    tol: float = 1e-3,
    train_every: int = 25,
    dynamics_steps: int = 200,
    train_sweeps: int | None = None,
) -> GPDPResult:
    """Fit GP^d on random transitions, then iterate the value backup on the sampled states.

    Args:
        env: an environment whose ``reset(options={"state": s})`` starts from ``s``.
        make_agent: ``make_agent(value_points)`` builds the agent holding the models; the sampled
            states (``n x d``) are its value support set.
        state_low, state_high: ``d`` bounds of the operating range.
        n_states: sampled states (the paper's GPDP used 400).
        seed: seeds the sampling and the random actions.
        max_sweeps: at most this many sweeps of value iteration.
        tol: stop when no target moves by more than ``tol`` times its scale in a sweep.
        train_every: re-fit GP^v's hyperparameters every this many sweeps (as online).
        dynamics_steps: Adam steps of the one offline GP^d fit.
        train_sweeps: re-fit GP^v only during the first this many sweeps, then keep its
            hyperparameters (``None``: throughout). With fixed models the sweeps after the
            second reuse the backup's linear map (one matrix-vector product each), so
            thousands of sweeps to a tight tolerance cost seconds.

    Returns:
        :class:`GPDPResult`.
    """
    rng = np.random.default_rng(seed)
    low, high = np.asarray(state_low, float), np.asarray(state_high, float)
    states = uniform_states(n_states, low, high, rng)
    agent = make_agent(states)
    a_low = agent.action_low.cpu().numpy()
    a_high = agent.action_high.cpu().numpy()
    env.reset(seed=seed)
    for s0 in states:
        s, _ = env.reset(options={"state": s0})
        a = rng.uniform(a_low, a_high)
        s1, *_ = env.step(a)
        agent.dynamics.observe(np.concatenate([s, a]), agent.state_change(s, s1))
    HyperparameterTrainer(agent.dynamics, steps=dynamics_steps, lr=agent.config.training.lr).step()
    value_trainer = HyperparameterTrainer(
        agent.value, steps=agent.config.training.steps, lr=agent.config.training.lr
    )
    change = np.inf
    sweeps = 0
    # no stop before GP^v's hyperparameters were fitted (with its initial ones the backup
    # contracts fast to nearly the one-step rewards: a "convergence" that means nothing)
    warmup = train_every if train_sweeps is None else max(train_sweeps, train_every)
    for sweeps in range(1, max_sweeps + 1):
        before = agent.value.targets.clone()
        agent.sweep(repeated=True)
        diff = (agent.value.targets - before).abs().max()
        change = float(diff / before.abs().max().clamp_min(1.0))
        if sweeps % train_every == 0 and (train_sweeps is None or sweeps <= train_sweeps):
            value_trainer.step()
        elif change < tol and sweeps > warmup:
            break
    gamma = agent.config.gamma
    return GPDPResult(agent, sweeps, change, gamma / (1.0 - gamma) * change)


# ------------------------------------------------------------- Fig. 1: GPDP on the pendulum
@dataclass(frozen=True)
class GPDPRun:
    """One GPDP solve and its evaluation run.

    Attributes:
        seed: seeds the sampled states and the random actions.
        eval_error: the evaluation error of its greedy policy (rad^2).
        sweeps: value-iteration sweeps performed.
        last_change: largest relative target change of the last sweep.
        converged: whether ``last_change`` fell below the tolerance.
        error_bound: ``gamma / (1 - gamma) x last_change`` (:class:`GPDPResult`).
        seconds: wall time of the solve and the evaluation (s).
        eval_states: ``50 x 2`` evaluation trajectory.
    """

    seed: int
    eval_error: float
    sweeps: int
    last_change: float
    converged: bool
    seconds: float
    eval_states: np.ndarray = field(repr=False)
    error_bound: float = math.inf


def run_gpdp(
    seed: int,
    *,
    n_states: int = 400,
    max_sweeps: int = 3000,
    tol: float = 1e-6,
    dynamics_steps: int = 200,
    max_speed: float = 6.0,
    train_sweeps: int | None = 300,
    **overrides: Any,
) -> GPDPRun:
    """GPDP as in the paper's Fig. 1 (:func:`~torchgpvi.baselines.solve_gpdp`), evaluated.

    By default GP^v's hyperparameters are fitted every 25 sweeps during the first 300, then
    kept while value iteration runs to a change per sweep below ``1e-6`` of the largest target
    (``gamma / (1 - gamma)`` times that: 2e-4 at ``gamma = 0.995``); seed 0 takes about 900
    sweeps, 70 s on one CPU thread.

    Args:
        seed: seeds the sampling and the random actions (>= 0).
        n_states: states sampled uniformly in ``[-pi, pi) x [-max_speed, max_speed]`` (paper:
            400).
        max_sweeps: value-iteration limit.
        tol: convergence tolerance (relative target change per sweep).
        dynamics_steps: Adam steps of the offline GP^d fit.
        train_sweeps: see :func:`solve_gpdp` (``None``: GP^v refitted throughout).
        max_speed: velocity extent of the sampled states (rad/s).
        **overrides: passed to :func:`~torchgpvi.presets.gpdp_agent` (agent settings).

    Returns:
        The :class:`GPDPRun`.
    """
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum
    from torchgpvi.presets import gpdp_agent

    seed = check_int(seed, "seed", minimum=0)
    n_states = check_int(n_states, "n_states", minimum=2)
    max_sweeps = check_int(max_sweeps, "max_sweeps", minimum=1)
    tol = check_positive(tol, "tol")
    max_speed = check_positive(max_speed, "max_speed")
    t0 = time.perf_counter()
    res = solve_gpdp(
        PaperPendulum(),
        lambda pts: gpdp_agent(pts, seed=seed, **overrides),
        state_low=np.array([-math.pi, -max_speed]),
        state_high=np.array([math.pi, max_speed]),
        n_states=n_states,
        seed=seed,
        max_sweeps=max_sweeps,
        tol=tol,
        dynamics_steps=dynamics_steps,
        train_sweeps=train_sweeps,
    )
    ev = evaluate_pendulum(res)
    res.agent.close()
    return GPDPRun(
        seed=seed,
        eval_error=ev.error,
        sweeps=res.sweeps,
        last_change=res.last_change,
        converged=res.last_change < tol,
        seconds=time.perf_counter() - t0,
        eval_states=np.array(ev.states),
        error_bound=res.error_bound,
    )


@dataclass(frozen=True)
class GPDPSummary:
    """GPDP over seeds.

    Attributes:
        runs: one :class:`GPDPRun` per seed.
        q25, median, q75: quartiles of the evaluation errors over seeds (rad^2).
    """

    runs: tuple[GPDPRun, ...]
    q25: float
    median: float
    q75: float

    @property
    def errors(self) -> np.ndarray:
        """``S`` evaluation errors."""
        return np.array([r.eval_error for r in self.runs])


def summarize_gpdp(runs: Sequence[GPDPRun]) -> GPDPSummary:
    """Median and quartiles of the GPDP evaluation errors (``numpy.percentile``, linear).

    Raises:
        InputValidationError: naming ``runs``.
    """
    runs = tuple(runs)
    if not runs or not all(isinstance(r, GPDPRun) for r in runs):
        raise InputValidationError("runs: expected a non-empty sequence of GPDPRun")
    q25, med, q75 = (
        float(q[0]) for q in episode_quartiles(np.array([[r.eval_error] for r in runs]))
    )
    return GPDPSummary(runs, q25, med, q75)


def run_gpdp_seeds(
    seeds: Sequence[int],
    *,
    jobs: int = 1,
    on_run: Callable[[GPDPRun], None] | None = None,
    quiet: bool = False,
    **kwargs: Any,
) -> GPDPSummary:
    """:func:`run_gpdp` for every seed, summarised.

    Args:
        seeds: distinct seeds (>= 0).
        jobs: worker processes (1: this process).
        on_run: called with each finished :class:`GPDPRun` (in seed order).
        quiet: hide the runs' :class:`~torchgpvi.errors.DivergenceWarning` lines (a run that
            does not converge can raise one per sweep; the guard still clips the targets).
        **kwargs: passed to :func:`run_gpdp` (``n_states``, ``max_sweeps``, ...).

    Raises:
        InputValidationError: naming ``seeds`` or ``jobs``.
    """
    seeds = check_seeds(seeds, "seeds")
    jobs = check_int(jobs, "jobs", minimum=1)
    fn = _run_gpdp_quiet if quiet else run_gpdp
    runs = parallel_map(fn, [((s,), kwargs) for s in seeds], jobs, on_run)
    return summarize_gpdp(runs)


def _run_gpdp_quiet(seed: int, **kwargs: Any) -> GPDPRun:
    """:func:`run_gpdp` with its divergence warnings hidden (module level: picklable)."""
    import warnings

    from torchgpvi.errors import DivergenceWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DivergenceWarning)
        return run_gpdp(seed, **kwargs)


def gpdp_results(summary: GPDPSummary, settings: dict[str, Any], optimum: float) -> dict[str, Any]:
    """GPDP over seeds as a results file (``benchmarks/gpdp.py --json``'s format, which
    ``scripts/docs_blocks`` reads): ``machine``, ``settings``, ``runs`` (per
    seed the :class:`GPDPRun` fields but the trajectory, and ``ratio`` to ``optimum``) and
    ``summary`` (median, quartiles, ``optimum``, ``converged``: how many runs converged).

    Args:
        summary: the runs (:func:`run_gpdp_seeds`).
        settings: what produced them (JSON-serialisable; ``tol`` is read by the docs).
        optimum: the reference error (> 0).
    """
    from torchgpvi.provenance import machine

    runs = []
    for r in summary.runs:
        row = {k: v for k, v in dataclasses.asdict(r).items() if k != "eval_states"}
        row["ratio"] = r.eval_error / optimum
        runs.append(row)
    return {
        "machine": machine("cpu"),
        "settings": dict(settings),
        "runs": runs,
        "summary": {
            "median": summary.median,
            "q25": summary.q25,
            "q75": summary.q75,
            "optimum": float(optimum),
            "converged": sum(r.converged for r in summary.runs),
        },
    }
