"""The paper's pendulum experiments (Sec. VII-A, Fig. 1 and Fig. 2) as library code.

* **Fig. 1**, the learning curve: for each :class:`Setting` (e.g. several sparsification
  thresholds ``nu_dynamics``), every seed learns online for some episodes with an evaluation run
  after each (:func:`~torchgpvi.evaluation.evaluate_pendulum`: greedy, noise-free, from
  ``[-pi, 0]``, error ``sum phi_t^2`` over 50 states). :func:`run_learning_curves` returns one
  :class:`LearningCurve` per setting (``seeds x episodes`` arrays), :func:`summarize` the median
  and quartiles per episode. The reference lines are the DP optimum (:func:`optimal_run`) and the
  GPDP baseline over seeds (:func:`run_gpdp_seeds`, summarised by :func:`summarize_gpdp`).
* **Fig. 2**, the angle during learning: :func:`angle_traces` takes the evaluation runs after
  episodes ``1..E`` of one seed, next to the DP optimal trajectory.

Seeds (and GPDP seeds) can run in parallel processes (``jobs``), one torch thread each. With
``jobs=1`` everything runs in the calling process, which keeps its own torch thread setting.
The CSV writers need only the standard library; the figure functions need matplotlib
(``pip install torchgpvi[plot]``; see :func:`torchgpvi.plots.available`).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from torchgpvi._validation import check_int, check_positive
from torchgpvi.agent import AgentConfig, OnlineValueIteration
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import EvalResult
from torchgpvi.training import EpisodeRecord

__all__ = [
    "OPTIMAL_ERROR",
    "BALANCED_FACTOR",
    "Setting",
    "nu_settings",
    "SeedRun",
    "LearningCurve",
    "CurveSummary",
    "GPDPRun",
    "GPDPSummary",
    "AngleTraces",
    "episode_quartiles",
    "run_seed",
    "run_learning_curves",
    "summarize",
    "from_episode_median",
    "gpdp_agent",
    "run_gpdp",
    "run_gpdp_seeds",
    "summarize_gpdp",
    "optimal_run",
    "angle_traces",
    "format_curve_table",
    "format_gpdp_table",
    "write_curve_csv",
    "write_angle_csv",
    "learning_curve_figure",
    "angle_figure",
]

OPTIMAL_ERROR = 112.353
"""Evaluation error of the optimal policy (finite-horizon DP on the true model, converged in the
grid; ``benchmarks/dp_convergence.py``). The paper prints 111.9."""

BALANCED_FACTOR = 1.25
"""An evaluation run within this factor of the optimum counts as "balanced" in the tables."""

DT = 0.1
"""The pendulum's control period (s): evaluation states are ``DT`` apart."""

_PRESET_ONLY = ("value_points", "value_max_speed")
_FIXED = ("state_dim", "action_low", "action_high", "periodic", "action_selection", "seed")

R = TypeVar("R")


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Setting:
    """One agent configuration of a learning curve: overrides of
    :data:`~torchgpvi.presets.PENDULUM_DEFAULTS` for :func:`~torchgpvi.presets.pendulum_agent`.

    Attributes:
        name: label in tables, CSV files and figures (non-empty).
        overrides: e.g. ``{"nu_dynamics": 0.5}``; keys are :data:`PENDULUM_DEFAULTS` keys or
            :class:`~torchgpvi.agent.AgentConfig` fields (validated here, naming the key).
        action_selection: ``"grid"`` or ``"gradient"``.

    Raises:
        InputValidationError: naming ``name``, ``action_selection``, ``overrides`` or the
            offending key.
    """

    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    action_selection: str = "grid"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputValidationError(f"name: expected a non-empty string, got {self.name!r}")
        if self.action_selection not in ("grid", "gradient"):
            raise InputValidationError(
                f"action_selection: expected 'grid' or 'gradient', got {self.action_selection!r}"
            )
        if not isinstance(self.overrides, Mapping):
            raise InputValidationError(
                f"overrides: expected a mapping, got {type(self.overrides).__name__}"
            )
        overrides = dict(self.overrides)
        allowed = {f.name for f in dataclasses.fields(AgentConfig)} - set(_FIXED)
        unknown = set(overrides) - allowed - set(_PRESET_ONLY)
        if unknown:
            raise InputValidationError(f"overrides: unknown settings {sorted(unknown)}")
        if "value_points" in overrides:
            check_int(overrides["value_points"], "value_points", minimum=0)
        if "value_max_speed" in overrides:
            check_positive(overrides["value_max_speed"], "value_max_speed")
        agent_fields = {k: v for k, v in overrides.items() if k not in _PRESET_ONLY}
        AgentConfig(state_dim=2, action_low=(-5.0,), action_high=(5.0,), **agent_fields)
        object.__setattr__(self, "overrides", overrides)

    @property
    def slug(self) -> str:
        """``name`` with every character outside ``[A-Za-z0-9._-]`` replaced by ``_`` (paths)."""
        return re.sub(r"[^A-Za-z0-9._-]", "_", self.name)


def nu_settings(
    nus: Sequence[float], *, action_selection: str = "grid", **overrides: Any
) -> list[Setting]:
    """One :class:`Setting` per dynamics sparsification threshold, named ``nu_d=<value>``.

    Args:
        nus: ``nu_dynamics`` values (>= 0, distinct).
        action_selection: of every setting.
        **overrides: shared further overrides.

    Raises:
        InputValidationError: naming ``nus``.
    """
    nus = list(nus)
    if not nus:
        raise InputValidationError("nus: expected at least one value")
    if len({float(v) for v in nus}) != len(nus):
        raise InputValidationError(f"nus: values must be distinct, got {nus}")
    return [
        Setting(
            f"nu_d={float(v):g}",
            {**overrides, "nu_dynamics": float(v)},
            action_selection=action_selection,
        )
        for v in nus
    ]


# --------------------------------------------------------------------------- learning curves
@dataclass(frozen=True)
class SeedRun:
    """The online learning of one seed under one setting.

    Attributes:
        setting: the setting's name.
        seed: seeds the agent, its preloaded value states and the environment.
        records: one :class:`~torchgpvi.training.EpisodeRecord` per episode (with
            ``eval_states``, ``50 x 2``).
        seconds: wall time of the run (s).
    """

    setting: str
    seed: int
    records: tuple[EpisodeRecord, ...]
    seconds: float


def _check_seeds(seeds: Sequence[int], name: str) -> tuple[int, ...]:
    try:
        out = tuple(seeds)
    except TypeError as exc:
        raise InputValidationError(f"{name}: expected a sequence of integers") from exc
    if not out:
        raise InputValidationError(f"{name}: expected at least one seed")
    out = tuple(check_int(s, name, minimum=0) for s in out)
    if len(set(out)) != len(out):
        raise InputValidationError(f"{name}: seeds must be distinct, got {list(out)}")
    return out


def run_seed(
    setting: Setting,
    seed: int,
    episodes: int,
    *,
    logdir: str | os.PathLike[str] | None = None,
) -> SeedRun:
    """Learn online for ``episodes`` episodes with an evaluation run after each.

    Args:
        setting: the agent configuration.
        seed: seeds the agent, its preloaded value states and the first environment reset.
        episodes: number of 5-second learning episodes (>= 1).
        logdir: if given, a TensorBoard run folder for this run (``charts/eval_error`` etc.).

    Returns:
        The :class:`SeedRun`.
    """
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum
    from torchgpvi.logging import TensorBoardLogger
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    if not isinstance(setting, Setting):
        raise InputValidationError(f"setting: expected a Setting, got {type(setting).__name__}")
    seed = check_int(seed, "seed", minimum=0)
    episodes = check_int(episodes, "episodes", minimum=1)
    logger = None
    if logdir is not None:
        logger = TensorBoardLogger(logdir)
        logger.record_hparams(
            {"setting": setting.name, "seed": seed, "action_selection": setting.action_selection}
            | dict(setting.overrides)
        )
    t0 = time.perf_counter()
    agent = pendulum_agent(
        seed, logger=logger, action_selection=setting.action_selection, **setting.overrides
    )

    def evaluate(ag: OnlineValueIteration) -> tuple[float, np.ndarray]:
        res = evaluate_pendulum(lambda s: ag.act(s, explore=False))
        return res.error, res.states

    try:
        records = train(PaperPendulum(), agent, episodes, evaluate=evaluate, seed=seed)
    finally:
        agent.close()
    return SeedRun(setting.name, seed, tuple(records), time.perf_counter() - t0)


@dataclass(frozen=True)
class LearningCurve:
    """All seeds of one setting; the array properties are ``S x E`` (seeds x episodes).

    Attributes:
        setting: the setting.
        runs: one :class:`SeedRun` per seed, in the order of the seeds given.
    """

    setting: Setting
    runs: tuple[SeedRun, ...]

    def _field(self, name: str) -> np.ndarray:
        return np.array([[getattr(r, name) for r in run.records] for run in self.runs], float)

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(run.seed for run in self.runs)

    @property
    def episodes(self) -> int:
        return len(self.runs[0].records)

    @property
    def errors(self) -> np.ndarray:
        """``S x E`` evaluation errors (rad^2)."""
        return self._field("eval_error")

    @property
    def n_dynamics(self) -> np.ndarray:
        """``S x E`` GP^d support sizes after each episode."""
        return self._field("n_dynamics")

    @property
    def n_value(self) -> np.ndarray:
        """``S x E`` GP^v support sizes after each episode."""
        return self._field("n_value")

    @property
    def step_ms(self) -> np.ndarray:
        """``S x E`` mean wall time per learning step (ms)."""
        return self._field("mean_step_ms")

    def eval_states(self, seed: int) -> np.ndarray:
        """``E x T x 2`` evaluation trajectories of ``seed`` (``T = 50``)."""
        for run in self.runs:
            if run.seed == seed:
                return np.stack([np.asarray(r.eval_states) for r in run.records])
        raise InputValidationError(f"seed: {seed} is not among the seeds {list(self.seeds)}")


def _worker(job: tuple[Callable[..., R], tuple[Any, ...], dict[str, Any]]) -> R:
    import torch

    torch.set_num_threads(1)
    fn, args, kwargs = job
    return fn(*args, **kwargs)


def _map(
    fn: Callable[..., R],
    calls: Sequence[tuple[tuple[Any, ...], dict[str, Any]]],
    jobs: int,
    on_result: Callable[[R], None] | None,
) -> list[R]:
    """``[fn(*a, **k) for a, k in calls]``, in ``jobs`` processes if ``jobs > 1`` (in order)."""
    if jobs == 1 or len(calls) == 1:
        out = []
        for a, k in calls:
            res = fn(*a, **k)
            if on_result is not None:
                on_result(res)
            out.append(res)
        return out
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_worker, (fn, a, k)) for a, k in calls]
        out = []
        for fut in futures:
            res = fut.result()
            if on_result is not None:
                on_result(res)
            out.append(res)
        return out


def run_learning_curves(
    settings: Sequence[Setting],
    seeds: Sequence[int],
    episodes: int,
    *,
    jobs: int = 1,
    logdir: str | os.PathLike[str] | None = None,
    on_run: Callable[[SeedRun], None] | None = None,
) -> list[LearningCurve]:
    """Fig. 1's learning curves: every setting x every seed, ``episodes`` episodes each.

    Args:
        settings: distinct-named :class:`Setting` objects.
        seeds: distinct seeds (>= 0).
        episodes: episodes per run (>= 1).
        jobs: worker processes (1: run in this process).
        logdir: if given, each run logs to ``logdir/<setting slug>__seed<seed>`` (TensorBoard).
        on_run: called with each finished :class:`SeedRun`, in submission order (progress).

    Returns:
        One :class:`LearningCurve` per setting, in the order given.

    Raises:
        InputValidationError: naming ``settings``, ``seeds``, ``episodes`` or ``jobs``.
    """
    settings = list(settings)
    if not settings or not all(isinstance(s, Setting) for s in settings):
        raise InputValidationError("settings: expected a non-empty sequence of Setting")
    if len({s.name for s in settings}) != len(settings):
        raise InputValidationError("settings: names must be distinct")
    seeds = _check_seeds(seeds, "seeds")
    episodes = check_int(episodes, "episodes", minimum=1)
    jobs = check_int(jobs, "jobs", minimum=1)
    calls = []
    for st in settings:
        for seed in seeds:
            log = None if logdir is None else os.path.join(logdir, f"{st.slug}__seed{seed}")
            calls.append(((st, seed, episodes), {"logdir": log}))
    runs = _map(run_seed, calls, jobs, on_run)
    n = len(seeds)
    return [LearningCurve(st, tuple(runs[i * n : (i + 1) * n])) for i, st in enumerate(settings)]


# --------------------------------------------------------------------------- statistics
def episode_quartiles(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """25th percentile, median and 75th percentile over seeds (``numpy.percentile``, linear).

    Args:
        values: ``S x E`` (seeds x episodes), finite.

    Returns:
        ``(q25, median, q75)``, each of shape ``E``.

    Raises:
        InputValidationError: naming ``values``.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
        raise InputValidationError(f"values: expected a non-empty S x E array, got {v.shape}")
    if not np.isfinite(v).all():
        raise InputValidationError("values: contains NaN or inf")
    q25, med, q75 = np.percentile(v, [25.0, 50.0, 75.0], axis=0)
    return q25, med, q75


@dataclass(frozen=True)
class CurveSummary:
    """Per-episode statistics of a :class:`LearningCurve` (every array has shape ``E``).

    Attributes:
        setting: the setting's name.
        n_seeds: ``S``.
        optimum: the reference error the ratios divide by.
        episodes: ``1 .. E``.
        q25, median, q75: quartiles of the evaluation error over seeds (rad^2).
        ratio: ``median / optimum``.
        balanced: seeds within :data:`BALANCED_FACTOR` of the optimum.
        n_dynamics, n_value: median support sizes over seeds.
        step_ms: median over seeds of the mean step time (ms).
    """

    setting: str
    n_seeds: int
    optimum: float
    episodes: np.ndarray
    q25: np.ndarray
    median: np.ndarray
    q75: np.ndarray
    ratio: np.ndarray
    balanced: np.ndarray
    n_dynamics: np.ndarray
    n_value: np.ndarray
    step_ms: np.ndarray

    def rows(self) -> list[dict[str, Any]]:
        """One dict per episode (the CSV's rows, less ``setting``)."""
        return [
            {
                "episode": int(self.episodes[e]),
                "median": float(self.median[e]),
                "q25": float(self.q25[e]),
                "q75": float(self.q75[e]),
                "ratio": float(self.ratio[e]),
                "balanced": int(self.balanced[e]),
                "n_seeds": self.n_seeds,
                "n_dynamics": float(self.n_dynamics[e]),
                "n_value": float(self.n_value[e]),
                "step_ms": float(self.step_ms[e]),
            }
            for e in range(len(self.episodes))
        ]


def summarize(curve: LearningCurve, optimum: float = OPTIMAL_ERROR) -> CurveSummary:
    """Median and quartiles per episode, the median's ratio to ``optimum``, support sizes.

    Args:
        curve: the learning curve.
        optimum: reference error (> 0), by default :data:`OPTIMAL_ERROR`.

    Raises:
        InputValidationError: naming ``curve`` or ``optimum``.
    """
    if not isinstance(curve, LearningCurve):
        raise InputValidationError(f"curve: expected a LearningCurve, got {type(curve).__name__}")
    optimum = check_positive(optimum, "optimum")
    err = curve.errors
    q25, med, q75 = episode_quartiles(err)
    return CurveSummary(
        setting=curve.setting.name,
        n_seeds=err.shape[0],
        optimum=optimum,
        episodes=np.arange(1, err.shape[1] + 1),
        q25=q25,
        median=med,
        q75=q75,
        ratio=med / optimum,
        balanced=np.sum(err <= BALANCED_FACTOR * optimum, axis=0),
        n_dynamics=np.median(curve.n_dynamics, axis=0),
        n_value=np.median(curve.n_value, axis=0),
        step_ms=np.median(curve.step_ms, axis=0),
    )


def from_episode_median(errors: np.ndarray, first: int = 5) -> float:
    """Median of all evaluation errors of episodes ``first .. E`` over all seeds.

    Args:
        errors: ``S x E``.
        first: 1-based first episode counted (``<= E``).

    Returns:
        The pooled median (``nan`` never: at least one value is counted).

    Raises:
        InputValidationError: naming ``errors`` or ``first``.
    """
    e = np.asarray(errors, dtype=float)
    if e.ndim != 2 or e.size == 0:
        raise InputValidationError(f"errors: expected a non-empty S x E array, got {e.shape}")
    first = check_int(first, "first", minimum=1)
    if first > e.shape[1]:
        raise InputValidationError(f"first: {first} exceeds the {e.shape[1]} episodes")
    return float(np.median(e[:, first - 1 :]))


# --------------------------------------------------------------------------- GPDP
def gpdp_agent(points: np.ndarray, *, seed: int = 0, **overrides: Any) -> OnlineValueIteration:
    """The agent holding GPDP's models: the pendulum defaults, every transition kept.

    Args:
        points: ``n x 2`` sampled states, GP^v's support set (targets 0).
        seed: the agent's generator seed.
        **overrides: :class:`~torchgpvi.agent.AgentConfig` fields (``gamma``, ``n_actions``...).

    Returns:
        An :class:`~torchgpvi.agent.OnlineValueIteration` with ``nu_dynamics = 0`` (GPDP keeps
        all its transitions) and ``nu_value`` irrelevant (its support set is fixed).
    """
    from torchgpvi.presets import PENDULUM_DEFAULTS
    from torchgpvi.rewards import QuadraticReward

    cfg = {k: v for k, v in PENDULUM_DEFAULTS.items() if k not in _PRESET_ONLY}
    cfg.update(nu_dynamics=0.0, nu_value=1e9)
    cfg.update(overrides)
    return OnlineValueIteration(
        2,
        [-5.0],
        [5.0],
        QuadraticReward([1.0, 1.0], periodic=[0]),
        periodic=[0],
        value_points=points,
        seed=seed,
        **cfg,
    )


@dataclass(frozen=True)
class GPDPRun:
    """One GPDP solve and its evaluation run.

    Attributes:
        seed: seeds the sampled states and the random actions.
        eval_error: the evaluation error of its greedy policy (rad^2).
        sweeps: value-iteration sweeps performed.
        last_change: largest relative target change of the last sweep.
        converged: whether ``last_change`` fell below the tolerance.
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


def run_gpdp(
    seed: int,
    *,
    n_states: int = 400,
    max_sweeps: int = 150,
    tol: float = 1e-3,
    dynamics_steps: int = 200,
    max_speed: float = 6.0,
    **overrides: Any,
) -> GPDPRun:
    """GPDP as in the paper's Fig. 1 (:func:`~torchgpvi.baselines.solve_gpdp`), evaluated.

    Args:
        seed: seeds the sampling and the random actions (>= 0).
        n_states: states sampled uniformly in ``[-pi, pi) x [-max_speed, max_speed]`` (paper:
            400).
        max_sweeps: value-iteration limit.
        tol: convergence tolerance (relative target change per sweep).
        dynamics_steps: Adam steps of the offline GP^d fit.
        max_speed: velocity extent of the sampled states (rad/s).
        **overrides: passed to :func:`gpdp_agent`.

    Returns:
        The :class:`GPDPRun`.
    """
    from torchgpvi.baselines import solve_gpdp
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum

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
    **kwargs: Any,
) -> GPDPSummary:
    """:func:`run_gpdp` for every seed, summarised.

    Args:
        seeds: distinct seeds (>= 0).
        jobs: worker processes (1: this process).
        on_run: called with each finished :class:`GPDPRun` (in seed order).
        **kwargs: passed to :func:`run_gpdp` (``n_states``, ``max_sweeps``, ...).

    Raises:
        InputValidationError: naming ``seeds`` or ``jobs``.
    """
    seeds = _check_seeds(seeds, "seeds")
    jobs = check_int(jobs, "jobs", minimum=1)
    runs = _map(run_gpdp, [((s,), kwargs) for s in seeds], jobs, on_run)
    return summarize_gpdp(runs)


# --------------------------------------------------------------------------- Fig. 2
def optimal_run() -> EvalResult:
    """The evaluation run of the finite-horizon DP policy on the true model (error ~112.35)."""
    from torchgpvi.baselines import solve_dp
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import evaluate_pendulum

    return evaluate_pendulum(solve_dp(PaperPendulum()))


@dataclass(frozen=True)
class AngleTraces:
    """Fig. 2's data: the angle in the evaluation runs after successive episodes of one seed.

    Attributes:
        setting: the setting's name.
        seed: the seed.
        time: ``T`` times ``0, 0.1, ..`` (s).
        phi: ``E x T`` angles (rad, wrapped to ``[-pi, pi)`` as the environment reports them);
            row ``e`` is the evaluation after episode ``e + 1``.
        errors: ``E`` evaluation errors of those runs.
        optimal_phi: ``T`` angles of the DP optimal run, or ``None``.
    """

    setting: str
    seed: int
    time: np.ndarray
    phi: np.ndarray
    errors: np.ndarray
    optimal_phi: np.ndarray | None = None


def angle_traces(curve: LearningCurve, seed: int, optimal: EvalResult | None = None) -> AngleTraces:
    """Collect :class:`AngleTraces` for ``seed`` of ``curve``.

    Args:
        curve: a learning curve holding ``seed``.
        seed: which run.
        optimal: the DP run (:func:`optimal_run`); its first ``T`` angles are kept.

    Raises:
        InputValidationError: naming ``curve``, ``seed`` or ``optimal``.
    """
    if not isinstance(curve, LearningCurve):
        raise InputValidationError(f"curve: expected a LearningCurve, got {type(curve).__name__}")
    states = curve.eval_states(seed)  # E x T x 2
    phi = states[..., 0]
    t = np.arange(phi.shape[1]) * DT
    opt = None
    if optimal is not None:
        opt = np.asarray(optimal.states, dtype=float)[:, 0]
        if opt.shape[0] < phi.shape[1]:
            raise InputValidationError(
                f"optimal: {opt.shape[0]} states, fewer than the {phi.shape[1]} evaluated"
            )
        opt = opt[: phi.shape[1]]
    run = next(r for r in curve.runs if r.seed == seed)
    errors = np.array([r.eval_error for r in run.records])
    return AngleTraces(curve.setting.name, seed, t, phi, errors, opt)


# --------------------------------------------------------------------------- tables and CSV
CURVE_HEADER = (
    f"{'ep':>3} {'q25':>8} {'median':>8} {'q75':>8} {'median/opt':>10} {'balanced':>8} "
    f"{'|D^d|':>6} {'|D^v|':>6} {'ms/step':>8}"
)


def format_curve_table(summary: CurveSummary) -> str:
    """The per-episode table of ``benchmarks/learning_curve.py`` (header line included)."""
    lines = [CURVE_HEADER]
    for row in summary.rows():
        lines.append(
            f"{row['episode']:>3} {row['q25']:8.1f} {row['median']:8.1f} {row['q75']:8.1f} "
            f"{row['ratio']:10.3f} {row['balanced']:>5}/{summary.n_seeds:<2} "
            f"{row['n_dynamics']:6.0f} {row['n_value']:6.0f} {row['step_ms']:8.1f}"
        )
    return "\n".join(lines)


def format_gpdp_table(summary: GPDPSummary, optimum: float = OPTIMAL_ERROR) -> str:
    """One line per GPDP seed, then the median and quartiles."""
    lines = [f"{'seed':>4} {'error':>8} {'error/opt':>9} {'sweeps':>6} {'converged':>9} {'s':>6}"]
    for r in summary.runs:
        lines.append(
            f"{r.seed:>4} {r.eval_error:8.1f} {r.eval_error / optimum:9.3f} {r.sweeps:>6} "
            f"{'yes' if r.converged else 'no':>9} {r.seconds:6.1f}"
        )
    lines.append(
        f"median {summary.median:.1f} ({summary.median / optimum:.3f} x opt), "
        f"quartiles {summary.q25:.1f} .. {summary.q75:.1f}"
    )
    return "\n".join(lines)


CURVE_COLUMNS = (
    "episode",
    "setting",
    "median",
    "q25",
    "q75",
    "ratio",
    "balanced",
    "n_seeds",
    "n_dynamics",
    "n_value",
    "step_ms",
)
"""Columns of :func:`write_curve_csv` (``ratio`` = median / optimum; support sizes and step
times are medians over seeds)."""


def write_curve_csv(path: str | os.PathLike[str], summaries: Sequence[CurveSummary]) -> None:
    """Fig. 1's data: one row per (setting, episode), columns :data:`CURVE_COLUMNS`."""
    if not summaries:
        raise InputValidationError("summaries: expected at least one CurveSummary")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
        w.writeheader()
        for s in summaries:
            for row in s.rows():
                w.writerow({"setting": s.setting, **row})


def write_angle_csv(path: str | os.PathLike[str], traces: AngleTraces) -> None:
    """Fig. 2's data: columns ``time_s``, ``dp_optimal`` (if any), ``episode_1 .. episode_E``
    (the angle in rad, one row per time step)."""
    cols = ["time_s"] + (["dp_optimal"] if traces.optimal_phi is not None else [])
    cols += [f"episode_{e + 1}" for e in range(traces.phi.shape[0])]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for j, t in enumerate(traces.time):
            row = [f"{t:.1f}"]
            if traces.optimal_phi is not None:
                row.append(repr(float(traces.optimal_phi[j])))
            row += [repr(float(v)) for v in traces.phi[:, j]]
            w.writerow(row)


# --------------------------------------------------------------------------- figures
def learning_curve_figure(
    summaries: Sequence[CurveSummary],
    *,
    optimum: float = OPTIMAL_ERROR,
    gpdp: GPDPSummary | None = None,
    log_y: bool = True,
) -> Any:
    """Fig. 1: the median evaluation error per episode with its quartile band, per setting, and
    the DP optimum and the GPDP median (with its quartiles, dotted) as horizontal lines.

    Returns:
        A matplotlib ``Figure`` (needs matplotlib).
    """
    from torchgpvi.plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for s in summaries:
        (line,) = ax.plot(s.episodes, s.median, marker="o", ms=3, label=f"{s.setting} (median)")
        ax.fill_between(s.episodes, s.q25, s.q75, color=line.get_color(), alpha=0.2, lw=0)
    ax.axhline(optimum, color="k", ls="--", lw=1, label=f"DP optimum ({optimum:.1f})")
    if gpdp is not None:
        ax.axhline(gpdp.median, color="tab:red", lw=1, label=f"GPDP median, {len(gpdp.runs)} seeds")
        for q in (gpdp.q25, gpdp.q75):
            ax.axhline(q, color="tab:red", lw=0.7, ls=":")
    if log_y:
        ax.set_yscale("log")
    ax.set_xlabel("episode")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("evaluation error  sum phi^2 (rad^2)")
    n = summaries[0].n_seeds if summaries else 0
    ax.set_title(f"pendulum swing-up: online value iteration, {n} seeds (quartile bands)")
    ax.legend(fontsize=8)
    return fig


def _continuous(phi: np.ndarray) -> np.ndarray:
    """The angle unwrapped (no jumps of 2 pi), shifted by a multiple of 2 pi so that its last
    sample lies in ``[-pi, pi)``: a run that ends upright ends near 0 and starts at ``-pi`` or
    ``+pi`` (hanging) depending on the side it swung up on."""
    u = np.unwrap(np.asarray(phi, dtype=float))
    return u - 2 * np.pi * np.round(u[-1] / (2 * np.pi))


def angle_figure(traces: AngleTraces) -> Any:
    """Fig. 2: the angle over time in the evaluation runs after each episode, and the DP optimum.

    For display the angle is unwrapped (see :func:`_continuous`): 0 is upright, ``+-pi`` (and
    ``+-3 pi``) hanging down, so that a swing-up is one continuous curve that ends near 0. The
    CSV of :func:`write_angle_csv` holds the wrapped angle the error squares.

    Returns:
        A matplotlib ``Figure`` (needs matplotlib).
    """
    from torchgpvi.plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    n = traces.phi.shape[0]
    for e in range(n):
        ax.plot(
            traces.time,
            _continuous(traces.phi[e]),
            color=cmap(e / max(n - 1, 1)),
            lw=1.2,
            label=f"after episode {e + 1} ({traces.errors[e]:.0f})",
        )
    if traces.optimal_phi is not None:
        ax.plot(traces.time, _continuous(traces.optimal_phi), "k--", lw=1.5, label="DP optimum")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ticks = np.arange(-2, 3) * math.pi
    ax.set_yticks(ticks, ["-2 pi", "-pi", "0", "pi", "2 pi"])
    for y in (-math.pi, math.pi):
        ax.axhline(y, color="k", lw=0.5, ls=":")
    ax.set_ylabel("phi (rad, unwrapped; +-pi = hanging down)")
    ax.set_title(f"evaluation runs during learning ({traces.setting}, seed {traces.seed})")
    ax.legend(fontsize=7, ncol=2, loc="best")
    return fig
