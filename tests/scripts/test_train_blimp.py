"""The blimp CLI end to end with a tiny budget: in a subprocess (as a user runs it), and in
process without matplotlib (CSV only)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchgpvi.cli import train_blimp
from torchgpvi.envs.blimp import BlimpParams
from torchgpvi.logging import list_tags

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "train_blimp.py"
TINY = ["--duration", "6", "--adaptation-duration", "6", "--change-time", "3", "--eval-steps", "8"]


def _header(path: Path) -> list[str]:
    with path.open() as f:
        return next(csv.reader(f))


def _rows(path: Path) -> int:
    with path.open() as f:
        return sum(1 for _ in f) - 1


def test_train_blimp_cli_writes_results_figures_and_logs(tmp_path):
    out, results, logdir = tmp_path / "out", tmp_path / "r.json", tmp_path / "logs"
    cmd = [sys.executable, str(SCRIPT), "--seed", "3", "--out", str(out)]
    cmd += ["--results", str(results), "--logdir", str(logdir), *TINY]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.count("seed 3: steady-state error") == 1
    (folder,) = logdir.iterdir()
    assert folder.name.startswith("train__Blimp__3__")
    assert json.loads((folder / "config.json").read_text())["duration"] == 6.0
    data = json.loads(results.read_text())
    assert data["seeds"] == [3]
    assert (
        data["settings"]["duration"] == 6.0
        and data["settings"]["agent"]["actions"]["grid_points"] == 41
    )
    online, adapt = data["online"], data["adaptation"]
    for key in ("steady_state_error_m", "settling_time_s", "n_dynamics", "n_value"):
        assert key in online
    assert online["n_value"] >= 100
    # the steady-state errors, recomputed from the flight's CSV: mean |h* - h| over the window
    with (out / "fig3_learning.csv").open() as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    goal, window = BlimpParams().goal_altitude, online["steady_state_window_s"]
    tail = [r for r in rows if r["time_s"] > rows[-1]["time_s"] - window]
    assert len(tail) == 12  # 6 s at 0.5 s: the window holds the whole flight
    for key, col in (("", "altitude_m"), ("baseline_", "dp_altitude_m")):
        mine = sum(abs(goal - r[col]) for r in tail) / len(tail)
        assert online[f"{key}steady_state_error_m"] == pytest.approx(mine, rel=1e-5, abs=1e-6)
    assert 0 < online["value_update_s"] < 1.0
    assert {
        "recovery_s",
        "recovery_s_without_projection",
        "recovery_s_frozen",
        "recovery_s_fixed_hyperparameters",
        "steady_before_m",
        "steady_after_m",
        "failed",
        "iae_ms",
    } <= adapt.keys()
    flights = {"projection", "no_projection", "frozen", "fixed_hyperparameters"}
    assert set(adapt["iae_ms"]) == set(adapt["steady_after_m"]) == flights
    assert adapt["mass_change_kg"] == 0.025 and adapt["threshold_m"] == 0.2
    # the per-seed lists, in seed order
    assert adapt["by_seed"]["recovery_s_frozen"] == [adapt["per_seed"][0]["recovery_s_frozen"]]
    assert online["by_seed"]["steady_state_error_m"] == [online["steady_state_error_m"]]
    assert adapt["by_seed"]["steady_after_m"]["frozen"] == [adapt["steady_after_m"]["frozen"]]
    assert _header(out / "fig3_learning.csv")[:6] == [
        "time_s",
        "altitude_m",
        "velocity_mps",
        "action",
        "dp_altitude_m",
        "error_to_dp_m",
    ]
    assert _rows(out / "fig3_learning.csv") == 12
    h4 = _header(out / "fig4_mass_change.csv")
    assert {"time_s", "extra_mass_kg", "altitude_projection_m", "altitude_no_projection_m"} <= set(
        h4
    )
    assert _rows(out / "fig4_mass_change.csv") == 12
    pytest.importorskip("matplotlib")
    assert (out / "fig3_learning.png").stat().st_size > 1000
    assert (out / "fig4_mass_change.png").stat().st_size > 1000
    tags = list_tags(str(folder / "seed3"))
    assert {"fig3/altitude_m", "fig4_projection/action", "support/dynamics"} <= set(tags["scalars"])


def test_train_blimp_without_matplotlib_writes_csv_only(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    out = tmp_path / "out"
    argv = ["--seed", "1", "--repeats", "2", "--out", str(out), "--logdir", str(tmp_path / "l")]
    assert train_blimp.main([*argv, "--results", str(tmp_path / "r.json"), *TINY]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "agent_seed1.pt",
        "agent_seed2.pt",
        "fig3_learning.csv",
        "fig4_mass_change.csv",
    ]
    printed = capsys.readouterr().out
    assert "(CSV only, no PNG)" in printed and "median over seeds [1, 2]" in printed
    data = json.loads((tmp_path / "r.json").read_text())
    per_seed = [s["steady_state_error_m"] for s in data["online"]["per_seed"]]
    assert len(per_seed) == 2
    assert data["online"]["steady_state_error_m"] == pytest.approx(sum(per_seed) / 2)
    by_seed = data["adaptation"]["by_seed"]
    assert by_seed["recovery_s"] == [s["recovery_s"] for s in data["adaptation"]["per_seed"]]
    assert len(by_seed["recovery_s_frozen"]) == len(by_seed["recovery_s_without_projection"]) == 2
    assert data["online"]["by_seed"]["steady_state_error_m"] == per_seed
    after = by_seed["steady_after_m"]["frozen"]
    assert by_seed["failed"]["frozen"] == [a > 0.2 for a in after]
    assert data["adaptation"]["failed"]["frozen"] == sum(a > 0.2 for a in after)
    rec = by_seed["recovery_s"]
    if None in rec:  # not recovered within the tiny flight: the median is undefined too
        assert data["adaptation"]["recovery_s"] is None
    else:
        assert math.isclose(data["adaptation"]["recovery_s"], sum(rec) / 2)


def test_train_blimp_prints_the_table_of_a_results_file(tmp_path, capsys):
    results = tmp_path / "r.json"
    argv = ["--seed", "2", "--logdir", str(tmp_path / "l"), "--out", str(tmp_path / "o")]
    argv += ["--flights", "frozen", "projection", "--results", str(results), *TINY]
    assert train_blimp.main(argv) == 0
    capsys.readouterr()
    assert train_blimp.main(["--table", str(results)]) == 0
    text = capsys.readouterr().out
    data = json.loads(results.read_text())
    after = data["adaptation"]["steady_after_m"]["frozen"]
    assert "| frozen (no learning) | " in text and "| 2 | " in text
    assert f"{after:.3f} ({after:.3f}-{after:.3f})" in text
    assert "without eq. 9" not in text  # not flown
    assert train_blimp.main(["--table", str(tmp_path / "missing.json")]) == 2
    assert capsys.readouterr().err.startswith("torchgpvi train blimp: error: --table")


def test_train_blimp_rejects_a_change_after_the_flight(tmp_path, capsys):
    argv = ["--change-time", "50", "--adaptation-duration", "40", "--logdir", str(tmp_path)]
    assert train_blimp.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("torchgpvi train blimp: error: --change-time 50.0") and "\n" not in err
    assert list(tmp_path.iterdir()) == []
