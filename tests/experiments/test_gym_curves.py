"""The Gymnasium learning curves with a tiny budget, and the docs' tables rendered from a results
file (every number in them from the file)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from benchmarks import render_gym_curves
from torchgpvi.experiments.gym_curves import TASKS, curve_arrays, markdown_tables, run_curve

ROOT = Path(__file__).resolve().parents[2]
TINY = {"capacity_dynamics": 20, "capacity_value": 30, "hyper_steps": 3, "background": False}


@pytest.fixture(scope="module")
def results():
    out = {"tasks": {}}
    for name in ("MountainCarContinuous-v0", "Pendulum-v1"):
        task = dataclasses.replace(
            TASKS[name], settings={**TASKS[name].settings, **TINY}, eval_seeds=(5,)
        )
        runs = {str(s): run_curve(task, s, steps=8, eval_every=4) for s in (0, 1)}
        out["tasks"][name] = {"env_id": task.env_id, "seeds": runs}
    return out


def test_run_curve_evaluates_at_the_step_counts(results):
    for task in results["tasks"].values():
        for run in task["seeds"].values():
            assert run["steps"] == [0, 4, 8] and len(run["returns"]) == 3
            assert run["n_dynamics"] <= 20 and run["config"]["dynamics"]["budget"] == 20
    mc = results["tasks"]["MountainCarContinuous-v0"]["seeds"]["0"]
    # before learning the greedy policy is one grid action for every state: a 999-step episode
    # without the goal returns -0.1 a^2 per step, a in [-1, 1]
    assert -99.9 - 1e-6 <= mc["returns"][0] <= 0.0


def test_tables_come_from_the_results(results, tmp_path):
    reference = json.loads((ROOT / "docs" / "data" / "gym_reference.json").read_text())
    text = markdown_tables(results, reference)
    steps, returns, seeds = curve_arrays(results["tasks"]["Pendulum-v1"])
    assert seeds == [0, 1] and list(steps) == [0, 4, 8]
    assert f"| 8 | {sorted(returns[:, 2])[0] / 2 + sorted(returns[:, 2])[1] / 2:.1f} |" in text
    assert "| sac | 94.7 | 1.1 | 50k steps |" in text  # the cited figure
    (tmp_path / "gym_x.json").write_text(json.dumps(results))
    doc = tmp_path / "doc.md"
    doc.write_text(f"intro\n{render_gym_curves.START}\nold\n{render_gym_curves.END}\nend\n")
    argv = ["--results", str(tmp_path / "gym_*.json"), "--doc", str(doc), "--figure", ""]
    assert render_gym_curves.main(argv) == 0
    out = doc.read_text()
    assert out.startswith("intro\n") and out.endswith("end\n") and "old" not in out
    assert text in out
