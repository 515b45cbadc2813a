"""scripts/reproduce_pendulum.py end to end with tiny budgets: files, columns, keys, CSV-only."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchgpvi.cli import reproduce_pendulum
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.experiments.pendulum import CURVE_COLUMNS
from torchgpvi.plots import available

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "reproduce_pendulum.py"
TINY = ["--episodes", "1", "--agent.value.preload", "20", "--agent.training.steps", "10"]
TINY += ["--gpdp-states", "40", "--gpdp-sweeps", "3"]


def test_cli_writes_csv_json_figures_and_logs(tmp_path):
    out, logs = tmp_path / "out", tmp_path / "logs"
    cmd = [sys.executable, str(SCRIPT), "--repeats", "1", "--nu", "0.2", "0.5", "--gpdp-seeds", "2"]
    cmd += TINY + ["--out", str(out), "--logdir", str(logs)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("median/opt") == 2 and "GPDP over 2 seeds" in res.stdout

    rows = list(csv.DictReader((out / "fig1_learning_curve.csv").open()))
    assert tuple(rows[0].keys()) == CURVE_COLUMNS
    assert [(r["setting"], r["episode"]) for r in rows] == [("nu_d=0.2", "1"), ("nu_d=0.5", "1")]
    summary = json.loads((out / "summary.json").read_text())
    assert {"args", "optimum", "settings", "gpdp", "fig2", "seconds", "files"} <= summary.keys()
    assert summary["optimum"] == pytest.approx(PENDULUM_OPTIMUM, abs=0.01)
    for name, row in zip(["nu_d=0.2", "nu_d=0.5"], rows):
        s = summary["settings"][name]
        assert s["seeds"] == [0] and s["median_from_episode_5"] is None
        assert float(row["median"]) == pytest.approx(s["errors"][0][0])  # one seed: the median
        assert s["overrides"]["nu_dynamics"] == float(name.split("=")[1])
        assert s["overrides"]["training"] == {"steps": 10}
        assert s["overrides"]["value"] == {"preload": 20}
    g = summary["gpdp"]
    assert [r["seed"] for r in g["runs"]] == [0, 1] and all(r["sweeps"] == 3 for r in g["runs"])
    assert g["q25"] <= g["median"] <= g["q75"]
    assert summary["fig2"]["setting"] == "nu_d=0.2" and summary["fig2"]["seed"] == 0

    angle = list(csv.reader((out / "fig2_angle.csv").open()))
    assert angle[0] == ["time_s", "dp_optimal", "episode_1"] and len(angle) == 51
    assert float(angle[1][1]) == pytest.approx(-3.14159, abs=1e-4)  # both start at [-pi, 0]
    assert float(angle[1][2]) == pytest.approx(-3.14159, abs=1e-4)
    assert float(angle[1][2]) ** 2 <= summary["settings"]["nu_d=0.2"]["errors"][0][0]
    (run,) = logs.iterdir()
    assert run.name.startswith("reproduce__PaperPendulum-v0__0__")
    assert {"nu_d_0.2__seed0", "nu_d_0.5__seed0", "config.json"} <= {p.name for p in run.iterdir()}
    pngs = {"fig1_learning_curve.png", "fig2_angle.png"}
    if available():
        assert pngs <= {p.name for p in out.iterdir()}
        assert all((out / p).stat().st_size > 1000 for p in pngs)
        assert pngs <= set(summary["files"])


def test_without_matplotlib_only_csv_and_json_are_written(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` now fails
    out = tmp_path / "out"
    argv = ["--repeats", "1", "--nu", "0.2", "--gpdp-seeds", "0", *TINY, "--out", str(out)]
    assert reproduce_pendulum.main([*argv, "--logdir", str(tmp_path / "runs")]) == 0
    assert "CSV files only" in capsys.readouterr().out
    files = sorted(p.name for p in out.iterdir())
    assert files == ["fig1_learning_curve.csv", "fig2_angle.csv", "summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gpdp"] is None and "fig1_learning_curve.png" not in summary["files"]


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--repeats", "0"], "--repeats 0"),
        (["--repeats", "2", "--fig2-seed", "2"], "--fig2-seed 2"),
        (["--nu", "0.2", "--fig2-setting", "0.5"], "--fig2-setting 0.5"),
        (["--nu", "0.2", "0.2"], "--nu"),
        (["--gpdp-seeds", "-1"], "--gpdp-seeds -1"),
        (["--agent.value.nu", "-1"], "nu_value"),
        (["--device", "cuda:0"], "--device cuda:0"),
    ],
)
def test_bad_arguments_exit_with_one_line_before_any_work(tmp_path, capsys, argv, flag):
    if argv[0] == "--device" and torch.cuda.is_available():
        pytest.skip("CUDA is available")
    assert reproduce_pendulum.main([*argv, "--logdir", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchgpvi reproduce pendulum: error:") and "\n" not in err
    assert flag in err
    assert not (tmp_path / "runs").exists()
