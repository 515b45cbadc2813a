#!/usr/bin/env python
"""The paper's blimp experiments: learn altitude control online (Fig. 3), then re-learn after a
+10 g loss of buoyancy (Fig. 4), with and without the eq. 9 projection.

    python scripts/train_blimp.py --seed 0 --out blimp_out --results blimp_out/results.json
    tensorboard --logdir runs

Writes ``fig3_learning.csv``/``.png`` and ``fig4_mass_change.csv``/``.png`` (PNGs only with
matplotlib) and the learned agent ``agent_seed<seed>.pt`` per seed to ``--out``. Thin by design:
it parses arguments and calls :mod:`torchgpvi.experiments.blimp`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import torch

from torchgpvi import plots
from torchgpvi.experiments import blimp as experiment
from torchgpvi.logging import TensorBoardLogger
from torchgpvi.presets import BLIMP, blimp_config


@dataclass(frozen=True)
class Args:
    seed: int = field(
        default=0, metadata={"help": "seed of the agent, its value states and the environment"}
    )
    repeats: int = field(
        default=1,
        metadata={"help": "run seeds seed .. seed+repeats-1; results are medians over them"},
    )
    out: str = field(
        default="blimp_out",
        metadata={"help": "folder for the CSV/PNG figures (of the first seed) and checkpoints"},
    )
    logdir: str | None = field(
        default=None,
        metadata={"help": "TensorBoard folder (default runs/Blimp__<seed>__<time>); per seed"},
    )
    results: str | None = field(
        default=None, metadata={"help": "write the measured numbers as JSON to this path"}
    )
    duration: float = field(
        default=300.0, metadata={"help": "simulated seconds of online learning (Fig. 3)"}
    )
    start_h: float = field(default=0.6, metadata={"help": "start altitude (m) of the learning"})
    eval_steps: int = field(
        default=240, metadata={"help": "steps of the final greedy, noise-free evaluation run"}
    )
    adaptation_duration: float = field(
        default=120.0, metadata={"help": "simulated seconds of each Fig. 4 flight"}
    )
    change_time: float = field(default=40.0, metadata={"help": "time (s) of the mass change"})
    mass_change: float = field(default=0.010, metadata={"help": "added mass (kg)"})
    gamma: float = field(default=BLIMP.gamma, metadata={"help": "discount factor"})
    sweeps: int = field(
        default=BLIMP.sweeps, metadata={"help": "value backups of all states per step"}
    )
    epsilon: float = field(default=BLIMP.epsilon, metadata={"help": "exploration probability"})


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(Args):
        typ = {"int": int, "float": float}.get(str(f.type), str)
        p.add_argument(
            "--" + f.name.replace("_", "-"), type=typ, default=f.default, help=f.metadata["help"]
        )
    args = Args(**vars(p.parse_args(argv)))
    if args.repeats < 1:
        p.error("--repeats: must be >= 1")
    if args.change_time >= args.adaptation_duration:
        p.error("--change-time: must be before the end of --adaptation-duration")
    return args


def _median(values: list[Any]) -> Any:
    if all(isinstance(v, dict) for v in values):
        return {k: _median([v[k] for v in values]) for k in values[0]}
    if all(isinstance(v, (int, float)) for v in values):
        finite = [float(v) for v in values if not math.isnan(float(v))]
        return statistics.median(finite) if len(finite) == len(values) else math.nan
    return values[0]


def _clean(obj: Any) -> Any:
    """NaN -> None, so the JSON is standard."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    logroot = args.logdir or os.path.join(
        "runs", f"Blimp__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    images = plots.available()
    overrides = {"gamma": args.gamma, "sweeps": args.sweeps, "epsilon": args.epsilon}
    online, adaptation = [], []
    for seed in range(args.seed, args.seed + args.repeats):
        logger = TensorBoardLogger(os.path.join(logroot, f"seed{seed}"))
        hp = {k: v for k, v in dataclasses.asdict(args).items() if v is not None}
        logger.record_hparams({**hp, "seed": seed, "logdir": logroot})
        ck = os.path.join(args.out, f"agent_seed{seed}.pt")
        try:
            res3 = experiment.run_online_learning(
                ck,
                seed=seed,
                duration_s=args.duration,
                start_h=args.start_h,
                eval_steps=args.eval_steps,
                agent_overrides=overrides,
                logger=logger,
            )
            res4 = experiment.run_adaptation(
                ck,
                seed=seed,
                duration_s=args.adaptation_duration,
                change_time_s=args.change_time,
                mass_change_kg=args.mass_change,
                logger=logger,
            )
        finally:
            logger.close()
        s3, s4 = res3.summary(), res4.summary()
        online.append(s3)
        adaptation.append(s4)
        if seed == args.seed:
            experiment.write_csv(
                os.path.join(args.out, "fig3_learning.csv"), experiment.fig3_columns(res3)
            )
            experiment.write_csv(
                os.path.join(args.out, "fig4_mass_change.csv"), experiment.fig4_columns(res4)
            )
            if images:
                import matplotlib.pyplot as plt

                for name, fig in (
                    ("fig3_learning.png", plots.fig3_figure(res3)),
                    ("fig4_mass_change.png", plots.fig4_figure(res4)),
                ):
                    fig.savefig(os.path.join(args.out, name), dpi=120)
                    plt.close(fig)
        print(
            f"seed {seed}: steady-state error {s3['steady_state_error_m']:.4f} m (last "
            f"{s3['steady_state_window_s']:.0f} s), settled (20-s mean |d| <= "
            f"{s3['settling_band_m']} m) after {s3['settling_time_s']:.1f} s, DP "
            f"{s3['baseline_steady_state_error_m']:.4f} m, |D^d| {s3['n_dynamics']}, |D^v| "
            f"{s3['n_value']}, value update {1e3 * s3['value_update_s']:.1f} ms; recovery "
            f"(|d| <= {s4['band_m']} m for {s4['hold_s']:.0f} s) {s4['recovery_s']:.1f} s with "
            f"eq. 9, {s4['recovery_s_without_projection']:.1f} s without, "
            f"{s4['recovery_s_frozen']:.1f} s frozen; IAE after the change "
            f"{s4['iae_ms']['projection']:.2f} / {s4['iae_ms']['no_projection']:.2f} / "
            f"{s4['iae_ms']['frozen']:.2f} m s",
            flush=True,
        )
    seeds = list(range(args.seed, args.seed + args.repeats))
    m3, m4 = _median(online), _median(adaptation)
    if args.repeats > 1:
        print(
            f"median over seeds {seeds}: steady-state error {m3['steady_state_error_m']:.4f} m, "
            f"settled after {m3['settling_time_s']:.1f} s, recovery {m4['recovery_s']:.1f} s "
            f"with eq. 9, {m4['recovery_s_without_projection']:.1f} s without; IAE "
            f"{m4['iae_ms']['projection']:.2f} / {m4['iae_ms']['no_projection']:.2f} / "
            f"{m4['iae_ms']['frozen']:.2f} m s",
            flush=True,
        )
    if args.results:
        out = {
            "seeds": seeds,
            "settings": {**dataclasses.asdict(args), "agent": blimp_config(**overrides).to_dict()},
            "online": {**m3, "per_seed": online},
            "adaptation": {**m4, "per_seed": adaptation},
        }
        folder = os.path.dirname(os.path.abspath(args.results))
        os.makedirs(folder, exist_ok=True)
        with open(args.results, "w") as f:
            json.dump(_clean(out), f, indent=2)
    print(f"figures in {args.out}; TensorBoard logs: {logroot}" + ("" if images else " (no PNG)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
