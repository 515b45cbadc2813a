"""scripts/reproduce_pendulum.py end to end with tiny budgets: files, columns, keys, CSV-only."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.experiments.pendulum import CURVE_COLUMNS
from torchgpvi.plots import available

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "reproduce_pendulum.py"
TINY = ["--episodes", "1", "--value-points", "20", "--set", "hyper_steps=10"]
TINY += ["--gpdp-states", "40", "--gpdp-sweeps", "3"]


def load_script(monkeypatch):
    spec = importlib.util.spec_from_file_location("reproduce_pendulum", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, mod)  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_cli_writes_csv_json_figures_and_logs(tmp_path):
    out, logs = tmp_path / "out", tmp_path / "logs"
    cmd = [sys.executable, str(SCRIPT), "--seeds", "1", "--nu", "0.2", "0.5", "--gpdp-seeds", "2"]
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
        assert s["overrides"]["hyper_steps"] == 10 and s["overrides"]["value_points"] == 20
    g = summary["gpdp"]
    assert [r["seed"] for r in g["runs"]] == [0, 1] and all(r["sweeps"] == 3 for r in g["runs"])
    assert g["q25"] <= g["median"] <= g["q75"]
    assert summary["fig2"]["setting"] == "nu_d=0.2" and summary["fig2"]["seed"] == 0

    angle = list(csv.reader((out / "fig2_angle.csv").open()))
    assert angle[0] == ["time_s", "dp_optimal", "episode_1"] and len(angle) == 51
    assert float(angle[1][1]) == pytest.approx(-3.14159, abs=1e-4)  # both start at [-pi, 0]
    assert float(angle[1][2]) == pytest.approx(-3.14159, abs=1e-4)
    assert float(angle[1][2]) ** 2 <= summary["settings"]["nu_d=0.2"]["errors"][0][0]
    assert sorted(p.name for p in logs.iterdir()) == ["nu_d_0.2__seed0", "nu_d_0.5__seed0"]
    pngs = {"fig1_learning_curve.png", "fig2_angle.png"}
    if available():
        assert pngs <= {p.name for p in out.iterdir()}
        assert all((out / p).stat().st_size > 1000 for p in pngs)
        assert pngs <= set(summary["files"])


def test_without_matplotlib_only_csv_and_json_are_written(tmp_path, monkeypatch, capsys):
    mod = load_script(monkeypatch)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` now fails
    out = tmp_path / "out"
    argv = ["--seeds", "1", "--nu", "0.2", "--gpdp-seeds", "0", *TINY, "--out", str(out)]
    assert mod.main(argv) == 0
    assert "CSV files only" in capsys.readouterr().out
    files = sorted(p.name for p in out.iterdir())
    assert files == ["fig1_learning_curve.csv", "fig2_angle.csv", "summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gpdp"] is None and "fig1_learning_curve.png" not in summary["files"]


def test_bad_arguments_exit_with_a_usage_error(monkeypatch, capsys):
    mod = load_script(monkeypatch)
    for argv, flag in [
        (["--seeds", "0"], "--seeds"),
        (["--seeds", "2", "--fig2-seed", "2"], "--fig2-seed"),
        (["--nu", "0.2", "--fig2-setting", "0.5"], "--fig2-setting"),
        (["--gpdp-seeds", "-1"], "--gpdp-seeds"),
        (["--set", "nu_value=-1"], "nu_value"),
        (["--set", "no_such_setting=1"], "unknown"),
        (["--set", "gamma"], "KEY=VALUE"),
    ]:
        with pytest.raises(SystemExit) as exc:
            mod.parse(argv)
        assert exc.value.code == 2 and flag in capsys.readouterr().err
    args = mod.parse(["--nu", "0.1", "0.5", "--seeds", "3", "--set", "gamma=0.98"])
    assert args.nu == (0.1, 0.5) and args.seeds == 3 and args.jobs == 1
    assert mod.overrides(args) == {"value_points": 200, "gamma": 0.98}
