#!/usr/bin/env python
"""Learn the paper's under-powered pendulum swing-up online (Algorithm 1), with TensorBoard logs.

    python scripts/train_pendulum.py --episodes 10 --seed 0
    tensorboard --logdir runs

Thin by design: it parses arguments into a config and calls library code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import torch

from torchgpvi import plots
from torchgpvi.envs import PaperPendulum
from torchgpvi.evaluation import PENDULUM_OPTIMUM, pendulum_evaluator
from torchgpvi.logging import TensorBoardLogger
from torchgpvi.presets import PENDULUM, pendulum_agent
from torchgpvi.training import EpisodeRecord, train


@dataclass(frozen=True)
class Args:
    episodes: int = field(default=10, metadata={"help": "number of 5-second learning episodes"})
    seed: int = field(
        default=0,
        metadata={"help": "seed of the agent, its preloaded value states and the environment"},
    )
    logdir: str | None = field(
        default=None,
        metadata={"help": "TensorBoard run folder (default runs/PaperPendulum-v0__<seed>__<time>)"},
    )
    results: str | None = field(
        default=None, metadata={"help": "write per-episode results as JSON to this path"}
    )
    checkpoint: str | None = field(
        default=None, metadata={"help": "save the agent here after every episode (atomic)"}
    )
    action_selection: str = field(
        default="grid",
        metadata={
            "help": "grid (argmax over the action grid) or gradient (grid argmax refined by "
            "gradient ascent)"
        },
    )
    device: str = field(default="cpu", metadata={"help": "torch device (cuda if you have one)"})
    gamma: float = field(default=PENDULUM.gamma, metadata={"help": "discount factor"})
    nu_dynamics: float = field(
        default=PENDULUM.dynamics.nu,
        metadata={"help": "distance threshold of the dynamics support set"},
    )
    nu_value: float = field(
        default=PENDULUM.value.nu,
        metadata={"help": "distance threshold of the value support set"},
    )
    n_actions: int = field(
        default=PENDULUM.actions.grid_points, metadata={"help": "size of the action grid"}
    )
    epsilon: float = field(default=PENDULUM.epsilon, metadata={"help": "exploration probability"})
    sweeps: int = field(
        default=PENDULUM.sweeps,
        metadata={"help": "value backups of all support states per step"},
    )
    value_noise_floor: float = field(
        default=PENDULUM.value.noise_floor,
        metadata={"help": "lower bound of GP^v's noise variance (value units squared)"},
    )
    value_points: int = field(
        default=PENDULUM.value.preload,
        metadata={"help": "value support states preloaded uniformly in the operating range"},
    )
    background: bool = field(
        default=False,
        metadata={
            "help": "train hyperparameters in background threads (non-deterministic) instead "
            "of every train_every steps"
        },
    )
    images: bool = field(
        default=True,
        metadata={"help": "log value/policy maps and evaluation trajectories (needs matplotlib)"},
    )
    progress: bool = field(default=True, metadata={"help": "show a progress bar per episode"})


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        doc = f.metadata.get("help", "")
        if f.type in ("bool", bool):  # --images / --no-images
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=doc)
        else:
            typ = {"int": int, "float": float}.get(str(f.type), str)
            p.add_argument(flag, type=typ, default=f.default, help=doc)
    ns = vars(p.parse_args(argv))
    args = Args(**ns)
    if args.action_selection not in ("grid", "gradient"):
        p.error("--action-selection: choose grid or gradient")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    torch.set_num_threads(1)
    logdir = args.logdir or os.path.join(
        "runs", f"PaperPendulum-v0__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    logger = TensorBoardLogger(logdir)
    logger.record_hparams({k: v for k, v in dataclasses.asdict(args).items() if v is not None})
    agent = pendulum_agent(
        args.seed,
        device=args.device,
        logger=logger,
        action_selection=args.action_selection,
        gamma=args.gamma,
        nu_dynamics=args.nu_dynamics,
        nu_value=args.nu_value,
        n_actions=args.n_actions,
        epsilon=args.epsilon,
        sweeps=args.sweeps,
        value_noise_floor=args.value_noise_floor,
        value_points=args.value_points,
        background=args.background,
    )
    env = PaperPendulum()
    images = args.images and plots.available()

    bar = None
    if args.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=env.params.max_steps if hasattr(env.params, "max_steps") else 50,
            leave=False,
            file=sys.stderr,
        )

    def on_step(t: int) -> None:
        if bar is not None:
            bar.update(1)

    def on_episode(rec: EpisodeRecord) -> None:
        if bar is not None:
            bar.reset()
        if images:
            import matplotlib.pyplot as plt

            fig = plots.value_and_policy_figure(agent, bounds=((-math.pi, math.pi), (-8.0, 8.0)))
            logger.record_image("images/value_and_policy", fig)
            plt.close(fig)
            fig = plots.trajectory_figure(
                rec.eval_states, title=f"evaluation after episode {rec.episode}"
            )
            logger.record_image("images/evaluation_trajectory", fig)
            plt.close(fig)
            logger.dump(rec.episode)
        if args.checkpoint:
            agent.save(args.checkpoint)
        line = (
            f"episode {rec.episode:3d}  eval error {rec.eval_error:8.1f} "
            f"({rec.eval_error / PENDULUM_OPTIMUM:5.2f} x opt)  |D^d| {rec.n_dynamics:4d}  "
            f"|D^v| {rec.n_value:4d}  {rec.mean_step_ms:6.1f} ms/step"
        )
        if bar is not None:
            bar.write(line)
        else:
            print(line, flush=True)

    try:
        records = train(
            env,
            agent,
            args.episodes,
            evaluate=pendulum_evaluator,
            seed=args.seed,
            logger=logger,
            on_episode=on_episode,
            on_step=on_step,
        )
    finally:
        if bar is not None:
            bar.close()
        agent.close()
    if args.results:
        out = {
            "optimal_error": PENDULUM_OPTIMUM,
            "config": {k: v for k, v in dataclasses.asdict(args).items()},
            "episodes": [r.as_dict() for r in records],
        }
        with open(args.results, "w") as f:
            json.dump(out, f, indent=2)
    print(
        f"TensorBoard logs: {logdir}  "
        f"(open with: tensorboard --logdir {os.path.dirname(logdir) or '.'})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
