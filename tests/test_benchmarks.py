"""The benchmark entry point runs and writes the figures the issue asks for (not a timing test)."""

from __future__ import annotations

import json
import math

from benchmarks import run

KEYS = ("sweep_ms_paper", "step_ms", "step_ms_p99", "sweep_ms_300", "speedup_vs_loop")


def test_quick_run_writes_the_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    figures = run.main(["--quick", "--json", str(out)])
    payload = json.loads(out.read_text())
    for k in KEYS:
        assert k in payload["figures"] and math.isfinite(payload["figures"][k]) and figures[k] > 0
    assert "sweep_ms_1000" not in figures  # --quick skips the 1,000-point row
    # the loop reference computes the same Q-values as the batched sweep
    assert figures["loop_max_abs_diff"] < 1e-6
    assert figures["step_ms_p99"] >= figures["step_ms"]
    text = capsys.readouterr().out
    assert "speed-up of the batched sweep over the loop" in text
    assert payload["machine"]["torch_threads"] == 1


def test_realtime_wait_compares_every_mode(tmp_path):
    from benchmarks import realtime_wait

    out = realtime_wait.main(
        [
            "--rounds",
            "1",
            "--warmup-episodes",
            "0",
            "--steps",
            "4",
            "--hz",
            "50",
            "--json",
            str(tmp_path / "w.json"),
        ]
    )
    assert set(out) == set(realtime_wait.MODES)
    for fig in out.values():
        assert fig["ticks"] == 4 and 0 < fig["act_ms_p50"] <= fig["act_ms_p99"] < 1e3
    assert (tmp_path / "w.json").exists()
