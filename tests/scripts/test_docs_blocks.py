"""The docs' generated numbers (``scripts/docs_blocks``): in sync with the results files,
re-rendered when one changes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from scripts import docs_blocks
from scripts.docs_blocks.pendulum import realtime_comparison
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM

ROOT = Path(__file__).resolve().parents[2]


def test_the_committed_docs_are_rendered_from_the_committed_results_files():
    assert docs_blocks.sync(ROOT, check=True) == [], "run scripts/render_docs.py"
    text = "".join((ROOT / d).read_text() for d in docs_blocks.DOCUMENTS)
    for name in docs_blocks.BLOCKS:  # every block is used somewhere
        assert f"<!-- results:{name}:start -->" in text, name


def _copy(tmp: Path) -> Path:
    for rel in [*docs_blocks.DOCUMENTS, "docs/data"]:
        src, dst = ROOT / rel, tmp / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy(src, dst)
    return tmp


def test_a_changed_results_file_makes_its_block_stale_and_rendering_rewrites_it(tmp_path):
    root = _copy(tmp_path)
    path = root / "docs/data/current/gpdp.json"
    data = json.loads(path.read_text())
    data["runs"][0]["eval_error"] = 1000.0  # seed 0 now fails
    path.write_text(json.dumps(data))
    both = ["docs/performance.md", "docs/experiments.md"]  # the table, the paper-vs-ours row
    assert docs_blocks.sync(root, check=True) == both
    before = (root / "docs/performance.md").read_text()
    assert docs_blocks.sync(root, check=True) == both  # check wrote nothing
    assert (root / "docs/performance.md").read_text() == before
    assert docs_blocks.sync(root) == both
    text = (root / "docs/performance.md").read_text()
    errors = np.array([r["eval_error"] for r in data["runs"]])
    opt = data["summary"]["optimum"]
    row = next(line.split() for line in text.splitlines() if "1000.0" in line)
    assert row[:3] == ["0", "1000.0", f"{1000.0 / opt:.3f}"]
    med = np.median(errors)
    assert f"median {med:.1f} ({med / opt:.3f} x the optimum" in text
    q25, q75 = np.percentile(errors, [25, 75])
    assert f"quartiles {q25:.1f} .. {q75:.1f}" in text
    paper = (root / "docs/experiments.md").read_text()
    assert f"| {med:.1f} ({med / opt:.3f} x; quartiles {q25 / opt:.3f}-{q75 / opt:.3f} x)" in paper
    assert docs_blocks.sync(root, check=True) == []
    # everything outside the blocks is untouched
    outside = before.split("<!-- results:gpdp-converged:start -->")[0]
    assert text.startswith(outside)


def test_the_readme_status_follows_the_default_curve(tmp_path):
    root = _copy(tmp_path)
    path = root / "docs/data/current/curves_seeds_0-9.json"
    data = json.loads(path.read_text())
    for run in data["runs"]:
        for rec in run[4:]:  # episodes 5-10 of every seed: 1.2 x the optimum
            rec["eval_error"] = 1.2 * data["optimum"]
    path.write_text(json.dumps(data))
    cite = ["README.md", "docs/experiments.md"]  # the status, the paper-vs-ours rows
    assert docs_blocks.sync(root) == cite
    readme = (root / "README.md").read_text()
    assert "from the fifth episode on is 1.20-1.20 x the optimum (seeds 0-9;" in readme
    assert "within the paper's 1.10 x in 0 (" in readme
    pooled = 1.2 * data["optimum"]
    paper = (root / "docs/experiments.md").read_text()
    assert f"{pooled:.1f} pooled over episodes 5-10 (1.200 x), 10 seeds" in paper


def test_unknown_blocks_are_named_and_the_script_checks(tmp_path, capsys):
    with pytest.raises(InputValidationError, match="no-such-block"):
        docs_blocks.render_text(
            "<!-- results:no-such-block:start -->\nx\n<!-- results:no-such-block:end -->", ROOT
        )
    from scripts import render_docs as mod

    root = _copy(tmp_path)
    assert mod.main(["--check", "--root", str(root)]) == 0
    (root / "README.md").write_text(
        (root / "README.md").read_text().replace("1.10 x in", "1.1 x in")
    )
    assert mod.main(["--check", "--root", str(root)]) == 1
    assert "README.md: stale" in capsys.readouterr().out
    assert mod.main(["--root", str(root)]) == 0 and mod.main(["--check", "--root", str(root)]) == 0


def test_the_reproduction_summary_gives_back_its_curves_and_gpdp():
    from torchgpvi.experiments import pendulum as ex

    data = json.loads((ROOT / "docs/data/current/reproduce_pendulum.json").read_text())
    summaries, gpdp = ex.summaries_from_results(data)
    assert [s.setting for s in summaries] == list(data["settings"])
    for s in summaries:
        rows = data["settings"][s.setting]["episodes"]
        np.testing.assert_array_equal(s.median, [r["median"] for r in rows])
        assert s.rows() == rows  # the same table the run printed
    assert gpdp is not None and gpdp.median == data["gpdp"]["median"]
    assert [r.eval_error for r in gpdp.runs] == [r["eval_error"] for r in data["gpdp"]["runs"]]
    with pytest.raises(InputValidationError, match="results"):
        ex.summaries_from_results({"optimum": 1.0})


def test_the_default_curve_tables_are_the_medians_of_their_files():
    text = docs_blocks.render_block("default-curves", ROOT)
    files = docs_blocks.current_files(ROOT, "curves")
    assert len(files) == 2 and all(f in text for f in files)
    for rel, part in zip(files, text.split("\n\n")):
        data = json.loads((ROOT / rel).read_text())
        errors = np.array([[r["eval_error"] for r in run] for run in data["runs"]])
        lines = [ln.split() for ln in part.splitlines() if ln.strip()[:1].isdigit()]
        assert [int(ln[0]) for ln in lines] == list(range(1, errors.shape[1] + 1))
        for ln, col in zip(lines, errors.T):
            q25, med, q75 = np.percentile(col, [25, 50, 75])
            assert ln[1:4] == [f"{q25:.1f}", f"{med:.1f}", f"{q75:.1f}"]
            assert ln[5] == f"{int((col <= 1.25 * data['optimum']).sum())}/{errors.shape[0]}"


def test_the_realtime_block_counts_the_episodes_within_the_target(tmp_path):
    rt = {
        "rows": [
            {"seed": s, "episode": e, "eval_error": 100.0 + s} for s in range(3) for e in (1, 2)
        ]
    }
    opt = PENDULUM_OPTIMUM
    sy = {"runs": [[{"eval_error": opt * f} for f in (2.0, 1.05)] for _ in range(2)]}
    text, figs = realtime_comparison(rt, sy, start=2)
    assert figs["synchronous"] == {
        "episodes": 1,
        "median_within": 1,
        "worst_median": pytest.approx(1.05),
        "fraction_within": 1.0,
    }
    assert figs["realtime"]["worst_median"] == pytest.approx(101.0 / opt)
    assert f"{101.0 / opt:.3f}" in text and "2/2" in text


def test_a_soak_block_is_the_table_of_its_results_file(tmp_path):
    root = _copy(tmp_path)
    path = root / "docs/data/soak_realtime_20000_lead.json"
    data = json.loads(path.read_text())
    data["windows"][3]["act_ms_p99"] = 12.345  # window 4000's act p99
    data["summary"]["missed_deadlines"] = 7
    path.write_text(json.dumps(data))
    assert docs_blocks.sync(root) == ["docs/history.md"]
    text = docs_blocks.render_block("soak-lead", root)
    row = next(line.split() for line in text.splitlines() if line.strip().startswith("4000 "))
    assert row[:5] == ["4000", f"{data['windows'][3]['step_ms_median']:.2f}"] + [
        f"{data['windows'][3]['step_ms_p99']:.2f}",
        "12.35",
        f"{data['windows'][3]['observe_ms_p99']:.2f}",
    ]
    assert "missed_deadlines: 7" in text
    assert len([ln for ln in text.splitlines() if ln.strip()[:1].isdigit()]) == 20  # windows


def test_a_realtime_run_block_is_the_report_of_its_results_file(tmp_path):
    from scripts.docs_blocks.timing import REALTIME_RUNS

    name = "realtime-run-10seeds-20ep"
    root = _copy(tmp_path)
    path = root / REALTIME_RUNS[name]
    data = json.loads(path.read_text())
    data["per_episode"][4].update(median_error=111.1, median_ratio=0.989, within_1_10=9)
    data["overall"]["missed_deadlines"] = 3
    path.write_text(json.dumps(data))
    assert docs_blocks.sync(root) == ["docs/history.md"]
    text = docs_blocks.render_block(name, root)
    row = next(ln.split() for ln in text.splitlines() if ln.startswith("  5 "))
    assert row[:4] == ["5", "111.1", "0.989", f"9/{data['per_episode'][4]['seeds']}"]
    assert f"missed deadlines 3 of {data['overall']['steps']}" in text
    assert len([ln for ln in text.splitlines() if ln[:3].strip().isdigit()]) == 20  # episodes
