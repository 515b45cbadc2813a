"""The CLI end to end with a tiny budget, in a subprocess (as a user runs it): the run folder,
its files, TensorBoard's steps, tags, images and HParams."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.logging import list_tags, read_scalars

ROOT = Path(__file__).resolve().parents[2]


def test_train_pendulum_cli_writes_the_run_folder(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts" / "train_pendulum.py"), "--episodes", "2"]
    cmd += ["--seed", "5", "--agent.value.preload", "30", "--logdir", str(tmp_path / "runs")]
    cmd += ["--no-progress", "--deterministic"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("eval error") == 2 and "\r" not in out.stdout  # plain lines
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name.startswith("train__PaperPendulum-v0__5__")
    assert {"config.json", "results.json", "agent.pt"} <= {p.name for p in run.iterdir()}
    config = json.loads((run / "config.json").read_text())
    assert config["episodes"] == 2 and config["agent"]["value"]["preload"] == 30
    assert config["agent"]["seed"] == 5
    data = json.loads((run / "results.json").read_text())
    assert data["optimal_error"] == PENDULUM_OPTIMUM
    eps = data["episodes"]
    assert [e["episode"] for e in eps] == [1, 2] and [e["total_steps"] for e in eps] == [50, 100]
    for e in eps:
        assert {"eval_error", "n_dynamics", "n_value", "mean_step_ms"} <= e.keys()
        assert e["eval_error"] >= 3.14159**2  # the start state alone contributes pi^2
    errors = [e["eval_error"] for e in eps]
    within = [i for i, e in enumerate(errors, 1) if e <= 1.1 * PENDULUM_OPTIMUM]
    assert data["episodes_to_1.10x"] == (within[0] if within else 3)

    tags = list_tags(str(run))
    for tag in [
        "charts/eval_error",
        "charts/episode_return",
        "support/dynamics",
        "support/value",
        "hyper/dynamics/phi/lengthscale_phi",
        "hyper/dynamics/phi_dot/lengthscale_torque",
        "hyper/value/lengthscale_phi_dot",
        "hyper/value/noise_var",
        "hyper/value/mll",
        "time/mean_step_ms",  # the agent's own time/* tags are the agent's tests' business
        "hparams/last_eval_error",
        "hparams/episodes_to_1.10x",
    ]:
        assert tag in tags["scalars"], (tag, tags["scalars"])
    assert {"images/value_and_policy", "images/evaluation_trajectory"} <= set(tags["images"])
    assert any("hyperparameters" in t for t in tags["tensors"])
    scalars = read_scalars(str(run))
    assert [s for s, _ in scalars["charts/eval_error"]] == [50, 100]  # environment steps
    f32 = {"rel": 1e-6}  # event files hold float32
    assert [v for _, v in scalars["charts/eval_error"]] == pytest.approx(errors, **f32)
    assert scalars["hparams/last_eval_error"][-1][1] == pytest.approx(errors[-1], **f32)
    agent = OnlineValueIteration.load(run / "agent.pt")
    assert agent.num_steps == 100 and len(agent.dynamics) >= 1
    assert torch.isfinite(agent.value.targets).all()


def test_the_default_run_is_the_real_time_agent_on_the_wall_clock(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts" / "train_pendulum.py"), "--episodes", "1"]
    cmd += ["--realtime", "40", "--agent.value.preload", "20", "--no-images", "--no-progress"]
    cmd += ["--logdir", str(tmp_path / "runs")]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "missed" in out.stdout and "act/observe/adopt p99" in out.stdout
    (run,) = (tmp_path / "runs").iterdir()
    data = json.loads((run / "results.json").read_text())
    rt = data["episodes"][0]["realtime"]
    assert rt["hz"] == 40.0 and rt["steps"] == 50
    assert {"act_ms_p99", "observe_ms_p99", "adopt_ms_p99", "missed_deadlines"} <= rt.keys()
    assert "sweeps_per_step" in rt
    assert data["config"]["agent"]["background"] is True
