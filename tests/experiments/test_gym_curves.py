"""The Gymnasium learning curves with a tiny budget, and the docs' tables rendered from a results
file (every number in them from the file)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import render_gym_curves
from torchgpvi.experiments.gym_curves import (
    EVAL_SEEDS,
    TASKS,
    curve_arrays,
    markdown_tables,
    pooled,
    run_curve,
)

ROOT = Path(__file__).resolve().parents[2]
TINY = {"capacity_dynamics": 20, "capacity_value": 30, "capacity_reward": 20, "hyper_steps": 3}


@pytest.fixture(scope="module")
def results():
    out = {"tasks": {}}
    for name in TASKS:
        task = dataclasses.replace(
            TASKS[name], settings={**TASKS[name].settings, **TINY}, eval_seeds=(3, 4)
        )
        runs = {str(s): run_curve(task, s, steps=8, eval_every=4) for s in (0, 1)}
        out["tasks"][name] = {"env_id": task.env_id, "seeds": runs}
    return out


def test_the_tasks_are_from_env_defaults_scored_from_random_starts():
    assert EVAL_SEEDS == tuple(range(10))
    for task in TASKS.values():
        assert task.eval_seeds == EVAL_SEEDS and task.settings == {}
    assert TASKS["Pendulum-v1"].make_reward is None  # the env's reward, learned
    assert TASKS["MountainCarContinuous-v0"].make_reward is None
    assert TASKS["Pendulum-v1 (closed-form reward)"].make_reward is not None


def test_run_curve_evaluates_at_the_step_counts(results):
    for name, task in results["tasks"].items():
        for run in task["seeds"].values():
            assert run["steps"] == [0, 4, 8] and len(run["returns"]) == 3
            assert [len(e) for e in run["episode_returns"]] == [2, 2, 2]
            np.testing.assert_allclose(run["returns"], np.mean(run["episode_returns"], axis=1))
            np.testing.assert_allclose(run["std"], np.std(run["episode_returns"], axis=1))
            assert run["learn_s"][0] == 0.0 and run["learn_s"] == sorted(run["learn_s"])
            assert run["ms_per_step"] == pytest.approx(1e3 * run["wall_s"] / 8)
            assert run["n_dynamics"] <= 20 and run["config"]["dynamics"]["budget"] == 20
            assert (run["n_reward"] > 0) == ("closed-form" not in name)
    mc = results["tasks"]["MountainCarContinuous-v0"]["seeds"]["0"]
    # before learning the greedy policy is one grid action for every state: a 999-step episode
    # without the goal returns -0.1 a^2 per step, a in [-1, 1]
    assert all(-99.9 - 1e-6 <= r <= 0.0 for r in mc["episode_returns"][0])


def test_tables_come_from_the_results(results, tmp_path):
    reference = json.loads((ROOT / "docs" / "data" / "gym_reference.json").read_text())
    text = markdown_tables(results, reference)
    task = results["tasks"]["Pendulum-v1"]
    steps, returns, seeds = curve_arrays(task)
    assert seeds == [0, 1] and list(steps) == [0, 4, 8]
    _, mean, std, n = pooled(task)
    flat = [r for s in ("0", "1") for r in task["seeds"][s]["episode_returns"][2]]
    assert n == 4 and mean[2] == pytest.approx(np.mean(flat))
    assert std[2] == pytest.approx(np.std(flat))
    row = f"| 8 | {mean[2]:.1f} ± {std[2]:.1f} | {returns[0, 2]:.1f} | {returns[1, 2]:.1f} |"
    assert row in text
    assert f"| torchgpvi | Pendulum-v1 | {mean[2]:.1f} | {std[2]:.1f} | 8 | 4 |" in text
    assert "| sac (RL Zoo) | MountainCarContinuous-v0 | 94.7 | 1.1 | 50k | 1443 |" in text
    (tmp_path / "gym_curves_x.json").write_text(json.dumps(results))
    doc = tmp_path / "doc.md"
    doc.write_text(f"intro\n{render_gym_curves.START}\nSTALE-BLOCK\n{render_gym_curves.END}\nend\n")
    argv = ["--results", str(tmp_path / "gym_curves_*.json"), "--doc", str(doc), "--figure", ""]
    assert render_gym_curves.main(argv) == 0
    out = doc.read_text()
    assert out.startswith("intro\n") and out.endswith("end\n") and "STALE-BLOCK" not in out
    assert text in out


def test_the_figure_renders(results, tmp_path):
    pytest.importorskip("matplotlib")
    from torchgpvi import plots

    reference = json.loads((ROOT / "docs" / "data" / "gym_reference.json").read_text())
    fig = plots.gym_curves_figure(results, reference)
    assert len(fig.axes) >= 2  # one panel per env (and its wall-time axis)
    fig.savefig(tmp_path / "f.png")


def test_the_learned_reward_is_compared_with_the_closed_form_pair_by_pair(results):
    from torchgpvi.experiments.gym_curves import reward_comparison

    tasks = results["tasks"]
    rows = reward_comparison(tasks["Pendulum-v1"], tasks["Pendulum-v1 (closed-form reward)"])
    a = np.array([tasks["Pendulum-v1"]["seeds"][s]["episode_returns"] for s in ("0", "1")])
    b = np.array(
        [tasks["Pendulum-v1 (closed-form reward)"]["seeds"][s]["episode_returns"] for s in "01"]
    )
    for j, r in enumerate(rows):
        d = (a[:, j] - b[:, j]).reshape(-1)
        assert r["difference"] == pytest.approx(d.mean())
        assert d.min() - 1e-9 <= r["low"] <= r["difference"] <= r["high"] <= d.max() + 1e-9
    # a run against itself: no difference, a zero-width interval
    same = reward_comparison(tasks["Pendulum-v1"], tasks["Pendulum-v1"])
    assert all(r["difference"] == r["low"] == r["high"] == 0.0 for r in same)
    reference = json.loads((ROOT / "docs" / "data" / "gym_reference.json").read_text())
    assert "the learned reward against the closed form" in markdown_tables(results, reference)
    with pytest.raises(ValueError, match="seeds"):
        reward_comparison(
            tasks["Pendulum-v1"], {"seeds": {"0": tasks["Pendulum-v1"]["seeds"]["0"]}}
        )
