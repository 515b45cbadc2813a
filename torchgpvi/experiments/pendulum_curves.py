"""Fig. 1's learning curves on the paper's pendulum: settings x seeds x episodes.

For each :class:`Setting` (e.g. several sparsification thresholds ``nu_dynamics``) every seed
learns online for some episodes (:func:`~torchgpvi.training.train`) with the evaluation run of
:func:`~torchgpvi.evaluation.pendulum_evaluator` after each (greedy, noise-free, from
``[-pi, 0]``, error ``sum phi_t^2`` over 50 states). :func:`run_learning_curves` returns one
:class:`LearningCurve` per setting (``seeds x episodes`` arrays), :func:`summarize` its median and
quartiles per episode as a :class:`CurveSummary`.

Seeds can run in parallel processes (``jobs``), one torch thread each. With ``jobs=1`` everything
runs in the calling process, which keeps its own torch thread setting.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from torchgpvi._parallel import check_seeds, parallel_map
from torchgpvi._validation import check_int, check_positive
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.statistics import episode_quartiles
from torchgpvi.training import EpisodeRecord

__all__ = [
    "BALANCED_FACTOR",
    "CurveSummary",
    "LearningCurve",
    "SeedRun",
    "Setting",
    "curve_results",
    "nu_settings",
    "run_learning_curves",
    "run_seed",
    "summarize",
    "summarize_arrays",
]

BALANCED_FACTOR = 1.25
"""An evaluation run within this factor of the optimum counts as "balanced" in the tables."""

_NOT_OVERRIDES = ("seed", "action_selection")  # given by the run and by the Setting itself


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Setting:
    """One agent configuration of a learning curve: overrides of the pendulum preset
    (:func:`~torchgpvi.presets.pendulum_agent`).

    Attributes:
        name: label in tables, CSV files and figures (non-empty).
        overrides: e.g. ``{"nu_dynamics": 0.5}``; any setting
            :func:`~torchgpvi.presets.pendulum_config` takes except ``seed`` and
            ``action_selection`` (validated there, naming the key).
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
        fixed = sorted(set(overrides) & set(_NOT_OVERRIDES))
        if fixed:
            raise InputValidationError(f"overrides: {fixed} are not settings of a Setting")
        from torchgpvi.presets import pendulum_config

        pendulum_config(action_selection=self.action_selection, **overrides)  # validates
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
    from torchgpvi.evaluation import pendulum_evaluator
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
    settings = {"background": False, **setting.overrides}  # reproducible unless asked
    agent = pendulum_agent(
        seed, logger=logger, action_selection=setting.action_selection, **settings
    )
    try:
        records = train(PaperPendulum(), agent, episodes, evaluate=pendulum_evaluator, seed=seed)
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
    seeds = check_seeds(seeds, "seeds")
    episodes = check_int(episodes, "episodes", minimum=1)
    jobs = check_int(jobs, "jobs", minimum=1)
    calls = []
    for st in settings:
        for seed in seeds:
            log = None if logdir is None else os.path.join(logdir, f"{st.slug}__seed{seed}")
            calls.append(((st, seed, episodes), {"logdir": log}))
    runs = parallel_map(run_seed, calls, jobs, on_run)
    n = len(seeds)
    return [LearningCurve(st, tuple(runs[i * n : (i + 1) * n])) for i, st in enumerate(settings)]


# --------------------------------------------------------------------------- statistics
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


def summarize(curve: LearningCurve, optimum: float = PENDULUM_OPTIMUM) -> CurveSummary:
    """Median and quartiles per episode, the median's ratio to ``optimum``, support sizes.

    Args:
        curve: the learning curve.
        optimum: reference error (> 0), by default :data:`~torchgpvi.evaluation.PENDULUM_OPTIMUM`.

    Raises:
        InputValidationError: naming ``curve`` or ``optimum``.
    """
    if not isinstance(curve, LearningCurve):
        raise InputValidationError(f"curve: expected a LearningCurve, got {type(curve).__name__}")
    return summarize_arrays(
        curve.setting.name, curve.errors, curve.n_dynamics, curve.n_value, curve.step_ms, optimum
    )


def summarize_arrays(
    setting: str,
    errors: np.ndarray,
    n_dynamics: np.ndarray,
    n_value: np.ndarray,
    step_ms: np.ndarray,
    optimum: float = PENDULUM_OPTIMUM,
) -> CurveSummary:
    """:func:`summarize` of ``S x E`` arrays (evaluation errors, support sizes, step times),
    e.g. read back from a results file.

    Raises:
        InputValidationError: naming ``optimum``.
    """
    optimum = check_positive(optimum, "optimum")
    err = np.asarray(errors, float)
    q25, med, q75 = episode_quartiles(err)
    return CurveSummary(
        setting=setting,
        n_seeds=err.shape[0],
        optimum=optimum,
        episodes=np.arange(1, err.shape[1] + 1),
        q25=q25,
        median=med,
        q75=q75,
        ratio=med / optimum,
        balanced=np.sum(err <= BALANCED_FACTOR * optimum, axis=0),
        n_dynamics=np.median(n_dynamics, axis=0),
        n_value=np.median(n_value, axis=0),
        step_ms=np.median(step_ms, axis=0),
    )


def curve_results(
    curve: LearningCurve, settings: dict[str, Any], optimum: float = PENDULUM_OPTIMUM
) -> dict[str, Any]:
    """A learning curve as a results file (``benchmarks/learning_curve.py --json``'s format,
    which ``scripts/docs_blocks`` reads): ``optimum``, ``args`` (``settings``:
    ``first_seed``, ``set`` (the overrides as ``KEY=VALUE``), ...) and ``runs`` (per seed the
    episode records as dicts).

    Args:
        curve: the curve.
        settings: what produced it (JSON-serialisable).
        optimum: the reference error.
    """
    runs = [[r.as_dict() for r in run.records] for run in curve.runs]
    return {"optimum": float(optimum), "args": dict(settings), "runs": runs}
