"""``torchgpvi train pendulum``: learn the paper's pendulum swing-up online, with TensorBoard.

The run folder ``<logdir>/<name>__PaperPendulum-v0__<seed>__<time>/`` holds ``config.json``
(written before learning starts), ``results.json`` (after every episode), the checkpoint
``agent.pt`` (after every episode) and the TensorBoard events; ``--results`` and
``--checkpoint`` put those two elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from torchgpvi.cli.common import (
    CLIError,
    Progress,
    RunArgs,
    RunFolder,
    agent_overrides,
    check_device,
    check_min,
    check_writable_dir,
    check_writable_file,
    close_agent,
    hparams,
    plain_args,
    run_command,
    write_json,
)
from torchgpvi.config import AgentConfig
from torchgpvi.presets import PENDULUM

__all__ = ["TrainPendulum", "main", "run"]

ENV = "PaperPendulum-v0"
STARVED = 0.5
"""Learner sweeps per step below which a real-time episode's learning is reported as starved
(the CPU is busy elsewhere: real-time learning quality depends on free CPU)."""
WITHIN = 1.10
"""The HParams metric ``hparams/episodes_to_1.10x`` counts episodes until this x the optimum."""


@dataclass(frozen=True)
class TrainPendulum(RunArgs):
    """Learn the paper's under-powered pendulum swing-up online (Algorithm 1) and evaluate it
    against the DP optimum after every episode; TensorBoard logs in the run folder."""

    episodes: int = 10
    """learning episodes, 5 s (50 steps at 10 Hz) each (>= 1)"""
    realtime: float | None = 10.0
    """control rate in Hz on the wall clock (the paper's pendulum: 10): every tick gets an action
    while the agent's learner process learns in the background (it skips sweeps and rounds when
    it falls behind, never data); None steps as fast as possible, learning every transition in
    the step (the in-process learner)"""
    deterministic: bool = False
    """the synchronous, bit-for-bit reproducible run: learning inside each step (no learner
    process, no wall clock); what CI and the tests use"""
    results: str | None = None
    """per-episode results JSON (None: <run folder>/results.json)"""
    checkpoint: str | None = None
    """agent checkpoint, saved atomically after every episode (None: <run folder>/agent.pt)"""
    images: bool = True
    """log the value/policy map (torque in N m) and the evaluation trajectory every episode
    (needs matplotlib: pip install torchgpvi[plot])"""
    agent: AgentConfig = PENDULUM
    """the agent: the pendulum preset (torchgpvi.presets.PENDULUM); any field can be changed,
    e.g. --agent.dynamics.nu 0.1 (rad, rad/s and N m: the distance mixes state and torque) or
    --agent.actions.selection gradient; --agent.seed is replaced by --seed"""


def check(args: TrainPendulum) -> None:
    """Every check that can fail, before any work (:class:`CLIError`)."""
    check_min(args.seed, "--seed", 0, "a seed")
    check_min(args.episodes, "--episodes", 1, "the number of learning episodes")
    if args.realtime is not None and not args.realtime > 0:
        raise CLIError(
            f"--realtime {args.realtime}: a control rate must be > 0 Hz (or None: no clock)"
        )
    check_device(args.device)
    check_writable_dir(args.logdir, "--logdir")
    if args.results is not None:
        check_writable_file(args.results, "--results")
    if args.checkpoint is not None:
        check_writable_file(args.checkpoint, "--checkpoint")
    if args.agent.state_dim != 2 or args.agent.action_dim != 1:
        raise CLIError("--agent.state-dim: the pendulum has a 2-D state and a 1-D torque")


def episodes_within(errors: Sequence[float], optimum: float, factor: float = WITHIN) -> int:
    """The first 1-based episode whose error is at most ``factor x optimum`` (``len + 1`` if
    none is)."""
    for i, e in enumerate(errors, 1):
        if e <= factor * optimum:
            return i
    return len(errors) + 1


def _realtime_text(rec) -> str:
    rt = rec.realtime
    if rt is None:
        return ""
    return (
        f"  act/observe/adopt p99 {rt['act_ms_p99']:.1f}/{rt['observe_ms_p99']:.1f}/"
        f"{rt['adopt_ms_p99']:.1f} ms  "
        f"missed {rt['missed_deadlines']}  sweeps/step {rt['sweeps_per_step']:.1f}"
        f"  dropped {rec.dropped}"
    )


def starved_warning(rec) -> str | None:
    """One line when the episode's real-time learning ran below :data:`STARVED` sweeps per
    step, else ``None``."""
    rt = rec.realtime
    if rt is None or not rt["sweeps_per_step"] < STARVED:
        return None
    return (
        f"warning: episode {rec.episode}: the learner ran {rt['sweeps_per_step']:.2f} sweeps "
        f"per step (< {STARVED}): real-time learning is starved of CPU (other jobs?); results "
        "will be worse than on a quiet machine (--deterministic does not depend on the CPU)"
    )


def run(args: TrainPendulum) -> int:
    """The command's body (after parsing)."""
    check(args)
    import torch

    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import pendulum_evaluator
    from torchgpvi.training import train

    torch.set_num_threads(1)
    folder = RunFolder(args.logdir, args.name or "train", ENV, args.seed)
    config, hz = _agent_config(args)
    plain = plain_args(args, config, folder)
    agent, logger = _start(args, config, folder, plain)
    env = PaperPendulum()
    progress = Progress(args.episodes * env.max_steps, "step", args.progress)
    episodes = _Episodes(args, agent, logger, progress, plain, folder)
    interrupted = False
    try:
        train(
            env,
            agent,
            args.episodes,
            evaluate=pendulum_evaluator,
            seed=args.seed,
            logger=logger,
            on_episode=episodes.done,
            on_step=lambda t: progress.update(1),
            hz=hz,
        )
        episodes.record_hparams()
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        progress.close()
        close_agent(agent, interrupted=interrupted)
    print(
        f"run folder: {folder.path}  (results, checkpoint, TensorBoard: "
        f"tensorboard --logdir {args.logdir})"
    )
    return 0


def _agent_config(args: TrainPendulum) -> tuple[AgentConfig, float | None]:
    """The agent's configuration (``--agent`` with ``--seed``, and the learner that the
    pacing needs) and the control rate (``None``: no wall clock)."""
    config = args.agent.replace(seed=args.seed)
    hz = None if args.deterministic else args.realtime
    if args.deterministic:
        config = config.replace(background=False)
    elif hz is not None:  # the wall clock's pacing: a learner process, act never waits
        config = config.replace(background=True)
    return config, hz


def _start(
    args: TrainPendulum, config: AgentConfig, folder: RunFolder, plain: dict[str, Any]
) -> tuple[Any, Any]:
    """Create the run folder, the TensorBoard logger and the agent, and write ``config.json``
    (a failed start leaves no folder behind); the agent and its logger."""
    from torchgpvi.logging import TensorBoardLogger
    from torchgpvi.presets import pendulum_agent

    with folder.starting():
        logger = TensorBoardLogger(folder.path)
        try:
            overrides = agent_overrides(config, PENDULUM)
            agent = pendulum_agent(args.seed, device=args.device, logger=logger, **overrides)
        except BaseException:
            logger.close()
            raise
        write_json(folder / "config.json", plain)
    return agent, logger


class _Episodes:
    """What follows every episode: the images, the checkpoint, the results file (rewritten
    each time, so an interrupted run keeps them) and one line of progress."""

    def __init__(
        self,
        args: TrainPendulum,
        agent: Any,
        logger: Any,
        progress: Progress,
        plain: dict[str, Any],
        folder: RunFolder,
    ) -> None:
        from torchgpvi import plots
        from torchgpvi.evaluation import PENDULUM_OPTIMUM

        self.args, self.agent, self.logger, self.progress = args, agent, logger, progress
        self.plain, self.optimum = plain, PENDULUM_OPTIMUM
        self.results = args.results or folder / "results.json"
        self.checkpoint = args.checkpoint or folder / "agent.pt"
        self.images = args.images and plots.available()
        self.records: list[Any] = []

    def done(self, rec: Any) -> None:
        """``train``'s ``on_episode``: record, save and report the episode ``rec``."""
        self.records.append(rec)
        if self.images:
            self._log_images(rec)
        self.agent.save(self.checkpoint)
        self._save_results()
        ratio = rec.eval_error / self.optimum
        progress = self.progress
        progress.status(eval_error=f"{rec.eval_error:.1f}", x_opt=f"{ratio:.2f}")
        progress.line(
            f"episode {rec.episode:3d}/{self.args.episodes}  eval error {rec.eval_error:8.1f} "
            f"({ratio:5.2f} x opt)  |D^d| {rec.n_dynamics:4d}  |D^v| {rec.n_value:4d}  "
            f"{rec.mean_step_ms:6.1f} ms/step{_realtime_text(rec)}  ETA {progress.eta()}"
        )
        warning = starved_warning(rec)
        if warning is not None:
            progress.line(warning)

    def _log_images(self, rec: Any) -> None:
        import matplotlib.pyplot as plt

        from torchgpvi import plots

        bounds = ((-math.pi, math.pi), (-8.0, 8.0))
        fig = plots.value_and_policy_figure(self.agent, bounds=bounds)
        self.logger.record_image("images/value_and_policy", fig)
        plt.close(fig)
        fig = plots.trajectory_figure(
            rec.eval_states, title=f"evaluation after episode {rec.episode}"
        )
        self.logger.record_image("images/evaluation_trajectory", fig)
        plt.close(fig)
        self.logger.dump(rec.total_steps)

    def _save_results(self) -> None:
        errors = [r.eval_error for r in self.records]
        write_json(
            self.results,
            {
                "optimal_error": self.optimum,
                "config": self.plain,
                "episodes_to_1.10x": episodes_within(errors, self.optimum),
                "episodes": [r.as_dict() for r in self.records],
            },
        )

    def record_hparams(self) -> None:
        """The run's HParams: its arguments and the last evaluation."""
        errors = [r.eval_error for r in self.records]
        self.logger.record_hparams(
            hparams(self.plain),
            {
                "hparams/last_eval_error": errors[-1],
                "hparams/last_error_ratio": errors[-1] / self.optimum,
                "hparams/episodes_to_1.10x": episodes_within(errors, self.optimum),
            },
        )
        self.logger.dump(self.records[-1].total_steps)


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi train pendulum [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi train pendulum", TrainPendulum, run, argv)
