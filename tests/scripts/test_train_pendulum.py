"""The CLI end to end with a tiny budget, in a subprocess (as a user runs it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.logging import list_tags

ROOT = Path(__file__).resolve().parents[2]


def test_train_pendulum_cli_writes_results_checkpoint_and_dashboards(tmp_path):
    logdir, results, ck = tmp_path / "run", tmp_path / "r.json", tmp_path / "agent.pt"
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "train_pendulum.py"),
        "--episodes",
        "2",
        "--seed",
        "5",
        "--value-points",
        "30",
        "--logdir",
        str(logdir),
        "--results",
        str(results),
        "--checkpoint",
        str(ck),
        "--no-progress",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("eval error") == 2
    data = json.loads(results.read_text())
    assert data["optimal_error"] > 100
    eps = data["episodes"]
    assert [e["episode"] for e in eps] == [1, 2]
    for e in eps:
        assert {"eval_error", "n_dynamics", "n_value", "mean_step_ms"} <= e.keys()
        assert e["eval_error"] >= 3.14159**2  # the start state alone contributes pi^2
    tags = list_tags(str(logdir))
    for tag in [
        "charts/eval_error",
        "charts/episode_return",
        "support/dynamics",
        "support/value",
        "hyper/dynamics/out0/lengthscale0",
        "hyper/value/out0/noise_var",
        "hyper/value/mll",
        "time/mean_step_ms",
        "time/sweep_ms",
        "time/dynamics_ms",
        "time/train_ms",
    ]:
        assert tag in tags["scalars"], (tag, tags["scalars"])
    assert {"images/value_and_policy", "images/evaluation_trajectory"} <= set(tags["images"])
    assert any("hyperparameters" in t for t in tags["tensors"])
    agent = OnlineValueIteration.load(ck)
    assert len(agent.dynamics) == eps[-1]["n_dynamics"] and agent.num_steps == 100
    assert torch.isfinite(agent.value.targets).all()
