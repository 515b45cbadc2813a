"""``scripts/reproduce_all.py``: the library's ``torchgpvi reproduce all`` regenerates every
results file the docs quote, the script re-renders the docs from them (a smoke run at toy sizes
into a scratch copy of the docs); and the library command alone writes into any folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scripts import docs_blocks
from scripts import reproduce_all as script
from tests.scripts.test_docs_blocks import _copy as copy_docs
from torchgpvi.cli import main as cli_main
from torchgpvi.errors import InputValidationError
from torchgpvi.plots import available as plots_available

ROOT = Path(__file__).resolve().parents[2]


def _scratch(tmp: Path) -> Path:
    """A copy of the documents and results files (what the command rewrites)."""
    return copy_docs(tmp / "checkout")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce_all")
    root = _scratch(tmp)
    before = {d: (root / d).read_text() for d in docs_blocks.DOCUMENTS}
    argv = ["--quick", "--root", str(root), "--logdir", str(tmp / "runs")]
    assert script.main([*argv, "--no-progress", "--jobs", "2"]) == 0
    return root, before, tmp


@pytest.mark.slow  # the whole quick reproduction (about 95 s on 2 cores)
def test_every_part_writes_its_results_and_the_index_names_them(quick_run):
    root, _, _ = quick_run
    data = root / "docs/data/current"
    index = json.loads((data / "index.json").read_text())
    assert index["quick"] is True
    assert list(index["parts"]) == ["curves", "gpdp", "pendulum-figures", "blimp"]
    for part, entry in index["parts"].items():
        assert entry["seconds"] > 0 and entry["machine"]["torch_threads"] == 1, part
        for f in entry["files"]:
            assert (data / f).exists(), (part, f)
    assert index["parts"]["curves"]["files"] == ["curves_seeds_0-0.json", "curves_seeds_1-1.json"]
    figures = [f for e in index["parts"].values() for f in e.get("figures", [])]
    if plots_available():
        assert sorted(figures) == [
            "blimp_fig3.png",
            "blimp_fig4.png",
            "pendulum_fig1.png",
            "pendulum_fig2.png",
        ]
        assert all((root / "docs/figures" / f).stat().st_size > 10_000 for f in figures)
    assert (data / "csv/pendulum_fig1_learning_curve.csv").exists()
    assert (data / "csv/blimp_fig4_mass_change.csv").exists()


@pytest.mark.slow  # the whole quick reproduction (about 95 s on 2 cores)
def test_the_headline_is_recomputed_from_the_files(quick_run):
    root, _, _ = quick_run
    data = root / "docs/data/current"
    index = json.loads((data / "index.json").read_text())
    head = index["headline"]
    for f, row in zip(index["parts"]["curves"]["files"], head["curves"]):
        curve = json.loads((data / f).read_text())
        errors = np.array([[r["eval_error"] for r in run] for run in curve["runs"]])
        assert errors.shape == (1, 5)
        np.testing.assert_allclose(row["median"], np.median(errors, 0) / curve["optimum"])
    gpdp = json.loads((data / "gpdp.json").read_text())
    err = [r["eval_error"] for r in gpdp["runs"]]
    assert head["gpdp"]["median"] == pytest.approx(np.median(err) / gpdp["summary"]["optimum"])
    blimp = json.loads((data / "blimp.json").read_text())
    seed = blimp["online"]["per_seed"][0]
    assert head["blimp"]["steady_state_error_m"] == pytest.approx(seed["steady_state_error_m"])
    assert head["blimp"]["seeds"] == 1 and blimp["seeds"] == [0]


@pytest.mark.slow  # the whole quick reproduction (about 95 s on 2 cores)
def test_the_docs_are_re_rendered_from_the_new_files(quick_run):
    root, before, _ = quick_run
    assert docs_blocks.sync(root, check=True) == []  # nothing left stale
    readme = (root / "README.md").read_text()
    assert readme != before["README.md"]
    assert "Over 1 seeds" in readme and "docs/data/current/curves_seeds_0-0.json" in readme
    paper = (root / "docs/experiments.md").read_text()
    assert "1 seeds (0-0); recovered" in paper  # the blimp table of the smoke run
    # outside the blocks nothing changed
    strip = docs_blocks.BLOCK.sub("", before["docs/experiments.md"])
    assert docs_blocks.BLOCK.sub("", paper) == strip


@pytest.mark.slow  # the whole quick reproduction (about 95 s on 2 cores)
def test_a_part_run_alone_keeps_the_others_entries(quick_run):
    root, _, tmp = quick_run
    index_path = root / "docs/data/current/index.json"
    old = json.loads(index_path.read_text())
    argv = ["--quick", "--root", str(root), "--logdir", str(tmp / "runs"), "--no-progress"]
    assert script.main([*argv, "--parts", "gpdp", "--no-render", "--jobs", "1"]) == 0
    new = json.loads(index_path.read_text())
    assert list(new["parts"]) == list(old["parts"])
    assert new["parts"]["curves"] == old["parts"]["curves"]
    assert new["parts"]["gpdp"]["seconds"] != old["parts"]["gpdp"]["seconds"]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--seeds", "0"], "--seeds"),
        (["--parts", "gpdp", "gpdp"], "distinct"),
        (["--device", "cuda"], "--device"),
    ],
)
def test_bad_options_are_named_before_any_work(tmp_path, capsys, extra, message):
    out = ["--out", str(tmp_path / "out")]
    argv = ["reproduce", "all", *out, "--logdir", str(tmp_path / "runs"), *extra]
    assert cli_main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--quick"], "would overwrite this checkout"),
        (["--quick", "--out", "elsewhere"], "--out: set by this script"),
        (["--root", "no/such/folder"], "not a folder"),
    ],
)
def test_the_script_refuses_to_overwrite_the_checkout_or_move_its_folders(
    tmp_path, capsys, extra, message
):
    assert script.main(["--logdir", str(tmp_path / "runs"), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_the_library_command_writes_results_and_figures_where_it_is_told(tmp_path):
    out, figures = tmp_path / "results", tmp_path / "figs"
    argv = ["reproduce", "all", "--quick", "--parts", "gpdp", "--out", str(out)]
    argv += ["--figures", str(figures), "--logdir", str(tmp_path / "runs"), "--no-progress"]
    assert cli_main(argv) == 0
    index = json.loads((out / "index.json").read_text())
    assert list(index["parts"]) == ["gpdp"] and index["parts"]["gpdp"]["files"] == ["gpdp.json"]
    gpdp = json.loads((out / "gpdp.json").read_text())
    assert [r["seed"] for r in gpdp["runs"]] == [0]
    assert "headline" not in index  # the docs' figures are the repository script's business
    assert not (tmp_path / "docs").exists() and figures.is_dir()


def test_a_missing_part_is_named(tmp_path):
    with pytest.raises(InputValidationError, match="reproduce all"):
        docs_blocks.current_files(tmp_path, "curves")
    index = tmp_path / "docs/data/current/index.json"
    index.parent.mkdir(parents=True)
    index.write_text(json.dumps({"parts": {}}))
    with pytest.raises(InputValidationError, match="--parts blimp"):
        docs_blocks.current_files(tmp_path, "blimp")


def _blimp_results(recovered: dict[str, bool], after: dict[str, float], frozen_fails: bool):
    flight = {
        "steady_after_m": after,
        "failed": {k: v > 0.2 for k, v in after.items()},
        "frozen_fails": frozen_fails,
        "mass_change_kg": 0.025,
        "change_time_s": 40.0,
        "recovery_s": 20.0 if recovered["projection"] else None,
        "recovery_s_without_projection": 20.0 if recovered["no_projection"] else None,
        "recovery_s_frozen": 20.0 if recovered["frozen"] else None,
    }
    online = {
        "steady_state_error_m": 0.05,
        "baseline_steady_state_error_m": 0.007,
        "n_dynamics": 100,
        "n_value": 100,
        "value_update_s": 0.003,
    }
    return {"seeds": [0], "online": {"per_seed": [online]}, "adaptation": {"per_seed": [flight]}}


def test_the_blimp_verdict_follows_the_paper_claim():
    names = ("projection", "no_projection", "frozen")
    good = _blimp_results(
        dict(zip(names, (True, False, False))), dict(zip(names, (0.05, 0.9, 0.8))), True
    )
    assert docs_blocks.blimp_figures(good)["reproduced"] is True
    # the frozen policy survives: the change needed no adaptation
    easy = _blimp_results(
        dict(zip(names, (True, False, True))), dict(zip(names, (0.05, 0.9, 0.08))), False
    )
    assert docs_blocks.blimp_figures(easy)["reproduced"] is False
    # eq. 9 no better than frozen
    bad = _blimp_results(
        dict(zip(names, (False, False, False))), dict(zip(names, (1.8, 1.9, 0.7))), True
    )
    fig = docs_blocks.blimp_figures(bad)
    assert fig["reproduced"] is False and fig["recovered"] == dict(zip(names, (0, 0, 0)))
    assert fig["after_m"] == dict(zip(names, (1.8, 1.9, 0.7)))


def test_the_first_seed_moves_the_seeds_of_a_part(tmp_path):
    root = _scratch(tmp_path)
    argv = ["--quick", "--root", str(root), "--logdir", str(tmp_path / "r"), "--no-progress"]
    assert script.main([*argv, "--seed", "3", "--parts", "gpdp", "--no-render"]) == 0
    data = json.loads((root / "docs/data/current/gpdp.json").read_text())
    assert [r["seed"] for r in data["runs"]] == [3] and data["settings"]["first_seed"] == 3
