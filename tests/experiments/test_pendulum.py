"""The pendulum experiments (Fig. 1, Fig. 2): statistics, CSV files, figures, tiny seeded runs."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from torchgpvi import plots
from torchgpvi.baselines.gpdp import GPDPRun, summarize_gpdp
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM, EvalResult
from torchgpvi.experiments import pendulum as ex
from torchgpvi.plots import available
from torchgpvi.statistics import episode_quartiles, from_episode_median
from torchgpvi.training import EpisodeRecord

TINY = {"value_points": 20, "hyper_steps": 10}  # a 1-episode run takes ~1-2 s


def fake_curve(errors: np.ndarray, name: str = "fake", seed0: int = 0) -> ex.LearningCurve:
    """A LearningCurve from known ``S x E`` errors (support sizes and states derived from them)."""
    g = np.random.default_rng(7)
    runs = []
    for i, row in enumerate(errors):
        records = tuple(
            EpisodeRecord(
                episode=e + 1,
                steps=50,
                episode_return=-float(v),
                eval_error=float(v),
                n_dynamics=10 * (e + 1) + i,
                n_value=100 + e + 2 * i,
                mean_step_ms=1.0 + i + e,
                max_step_ms=2.0 + i + e,
                eval_states=np.stack([g.uniform(-np.pi, np.pi, 50), g.normal(size=50)], -1),
            )
            for e, v in enumerate(row)
        )
        runs.append(ex.SeedRun(name, seed0 + i, records, 1.0))
    return ex.LearningCurve(ex.Setting(name), tuple(runs))


def test_episode_quartiles_match_numpy_and_a_hand_computed_case():
    q25, med, q75 = episode_quartiles(np.array([[1.0, 10.0], [2, 20], [3, 30], [4, 40]]))
    np.testing.assert_allclose(med, [2.5, 25.0])
    np.testing.assert_allclose(q25, [1.75, 17.5])
    np.testing.assert_allclose(q75, [3.25, 32.5])
    v = np.random.default_rng(0).gamma(2.0, 50.0, size=(7, 5))
    got = np.stack(episode_quartiles(v))
    np.testing.assert_allclose(got, np.percentile(v, [25, 50, 75], axis=0))
    for bad in (np.ones(3), np.ones((0, 2)), np.array([[1.0, np.nan]])):
        with pytest.raises(InputValidationError, match="values"):
            episode_quartiles(bad)


def test_summarize_ratios_balanced_counts_and_support_medians():
    err = np.array([[300.0, 120.0, 115.0], [350.0, 150.0, 130.0], [320.0, 139.0, 141.0]])
    s = ex.summarize(fake_curve(err), optimum=112.0)
    np.testing.assert_array_equal(s.episodes, [1, 2, 3])
    np.testing.assert_allclose(s.median, np.median(err, axis=0))
    np.testing.assert_allclose(s.ratio, np.median(err, axis=0) / 112.0)
    np.testing.assert_array_equal(s.balanced, [0, 2, 2])  # <= 1.25 x 112 = 140
    np.testing.assert_allclose(s.n_dynamics, [11, 21, 31])  # 10 (e + 1) + seed index, median
    np.testing.assert_allclose(s.n_value, [102, 103, 104])
    rows = s.rows()
    assert [r["episode"] for r in rows] == [1, 2, 3] and rows[1]["q75"] == pytest.approx(144.5)
    table = ex.format_curve_table(s).splitlines()
    assert len(table) == 4 and table[0].split()[:3] == ["ep", "q25", "median"]
    assert table[2].split()[2] == "139.0" and "2/3" in table[2]
    with pytest.raises(InputValidationError, match="optimum"):
        ex.summarize(fake_curve(err), optimum=0.0)


def test_from_episode_median_pools_seeds_and_later_episodes():
    err = np.arange(1.0, 13.0).reshape(2, 6)  # episodes 5..6: 5, 6, 11, 12
    assert from_episode_median(err, 5) == pytest.approx(8.5)
    assert from_episode_median(err, 1) == pytest.approx(6.5)
    with pytest.raises(InputValidationError, match="first"):
        from_episode_median(err, 7)


def test_gpdp_summary_matches_numpy_percentiles():
    errs = [334.0, 205.5, 180.0, 400.0, 150.0]
    runs = [GPDPRun(i, e, 150, 0.5, False, 1.0, np.zeros((50, 2))) for i, e in enumerate(errs)]
    s = summarize_gpdp(runs)
    np.testing.assert_allclose([s.q25, s.median, s.q75], np.percentile(errs, [25, 50, 75]))
    np.testing.assert_array_equal(s.errors, errs)
    text = ex.format_gpdp_table(s, 112.0)
    assert "median 205.5" in text and len(text.splitlines()) == 7
    with pytest.raises(InputValidationError, match="runs"):
        summarize_gpdp([])


def test_settings_validate_their_overrides_by_name():
    s = ex.nu_settings([0.1, 0.5], value_points=30)
    assert [x.name for x in s] == ["nu_d=0.1", "nu_d=0.5"]
    assert s[1].overrides == {"value_points": 30, "nu_dynamics": 0.5} and s[0].slug == "nu_d_0.1"
    with pytest.raises(InputValidationError, match="nu_dynamics"):
        ex.Setting("x", {"nu_dynamics": -1.0})
    with pytest.raises(InputValidationError, match="unknown"):
        ex.Setting("x", {"nu_dynamic": 0.2})
    with pytest.raises(InputValidationError, match="value_points"):
        ex.Setting("x", {"value_points": -3})
    with pytest.raises(InputValidationError, match="action_selection"):
        ex.Setting("x", action_selection="random")
    with pytest.raises(InputValidationError, match="nus"):
        ex.nu_settings([0.2, 0.2])
    st = ex.Setting("x", TINY)
    for kwargs, name in [
        ({"seeds": []}, "seeds"),
        ({"seeds": [1, 1]}, "seeds"),
        ({"seeds": [-1]}, "seeds"),
        ({"episodes": 0}, "episodes"),
        ({"jobs": 0}, "jobs"),
    ]:
        call = {"seeds": [0], "episodes": 1, "jobs": 1, **kwargs}
        with pytest.raises(InputValidationError, match=name):
            ex.run_learning_curves([st], call["seeds"], call["episodes"], jobs=call["jobs"])
    with pytest.raises(InputValidationError, match="settings"):
        ex.run_learning_curves([st, ex.Setting("x")], [0], 1)


def test_seeded_tiny_runs_are_deterministic_and_parallel_runs_agree(tmp_path):
    settings = [ex.Setting("a", TINY)]
    seen = []
    (one,) = ex.run_learning_curves(settings, [0, 3], 1, on_run=seen.append)
    (par,) = ex.run_learning_curves(settings, [0, 3], 1, jobs=2, logdir=tmp_path)
    assert [r.seed for r in seen] == [0, 3] and one.seeds == (0, 3) == par.seeds
    assert one.errors.shape == (2, 1) and np.all(one.errors >= math.pi**2)
    np.testing.assert_array_equal(one.errors, par.errors)  # same seed, other process
    np.testing.assert_array_equal(one.eval_states(3), par.eval_states(3))
    np.testing.assert_array_equal(one.n_dynamics, par.n_dynamics)
    assert one.errors[0, 0] != one.errors[1, 0]  # the seed matters
    assert one.eval_states(0).shape == (1, 50, 2)
    np.testing.assert_allclose(one.eval_states(0)[0, 0], [-math.pi, 0.0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a__seed0", "a__seed3"]
    with pytest.raises(InputValidationError, match="seed"):
        one.eval_states(1)


def _optimal(T: int = 60) -> EvalResult:
    phi = np.linspace(-math.pi, 0.0, T)
    st = np.stack([phi, np.zeros(T)], -1)
    return EvalResult(float(np.sum(phi**2)), st, np.zeros((T, 1)), np.zeros(T), st[-1])


def test_angle_traces_and_their_csv(tmp_path):
    curve = fake_curve(np.array([[300.0, 200.0, 120.0], [310.0, 210.0, 130.0]]), seed0=4)
    tr = ex.angle_traces(curve, 5, _optimal())
    assert tr.phi.shape == (3, 50) and tr.time.shape == (50,) and tr.optimal_phi.shape == (50,)
    np.testing.assert_allclose(tr.time[:3], [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(tr.phi, curve.eval_states(5)[..., 0])
    np.testing.assert_array_equal(tr.errors, [310.0, 210.0, 130.0])
    path = tmp_path / "fig2.csv"
    ex.write_angle_csv(path, tr)
    rows = list(csv.reader(path.open()))
    assert rows[0] == ["time_s", "dp_optimal", "episode_1", "episode_2", "episode_3"]
    assert len(rows) == 51
    back = np.array([[float(x) for x in r] for r in rows[1:]])
    np.testing.assert_array_equal(back[:, 2:].T, tr.phi)  # repr round-trips exactly
    np.testing.assert_array_equal(back[:, 1], tr.optimal_phi)
    with pytest.raises(InputValidationError, match="seed"):
        ex.angle_traces(curve, 0)
    with pytest.raises(InputValidationError, match="optimal"):
        ex.angle_traces(curve, 4, _optimal(10))


def test_curve_csv_has_one_row_per_setting_and_episode(tmp_path):
    a = ex.summarize(fake_curve(np.array([[300.0, 120.0], [350.0, 150.0]]), "nu_d=0.2"))
    b = ex.summarize(fake_curve(np.array([[200.0, 110.0], [250.0, 130.0]]), "nu_d=0.5"))
    path = tmp_path / "fig1.csv"
    ex.write_curve_csv(path, [a, b])
    rows = list(csv.DictReader(path.open()))
    assert tuple(rows[0].keys()) == ex.CURVE_COLUMNS
    assert [(r["setting"], r["episode"]) for r in rows] == [
        ("nu_d=0.2", "1"),
        ("nu_d=0.2", "2"),
        ("nu_d=0.5", "1"),
        ("nu_d=0.5", "2"),
    ]
    assert float(rows[3]["median"]) == pytest.approx(120.0)
    assert float(rows[3]["ratio"]) == pytest.approx(120.0 / PENDULUM_OPTIMUM)
    assert float(rows[0]["q25"]) == pytest.approx(312.5) and rows[0]["n_seeds"] == "2"


def test_displayed_angle_is_continuous_and_ends_in_the_principal_range():
    phi = np.array([-3.0, -2.8, -3.1, 3.0, 2.0, 1.0, 0.1])  # -3.1 -> 3.0 crosses -pi == pi
    u = plots._continuous(phi)
    assert np.all(np.abs(np.diff(u)) <= 1.0 + 1e-12) and -math.pi <= u[-1] < math.pi
    np.testing.assert_allclose(u[-1], 0.1)
    np.testing.assert_allclose(np.cos(u), np.cos(phi), atol=1e-12)  # same angles mod 2 pi
    np.testing.assert_allclose(u[0], -3.0 + 2 * math.pi)  # it swung up on the positive side


@pytest.mark.skipif(not available(), reason="matplotlib not installed")
def test_figures_have_a_band_per_setting_and_reference_lines(tmp_path):
    import matplotlib.pyplot as plt

    s = [
        ex.summarize(fake_curve(np.array([[300.0, 120.0], [350.0, 150.0]]), "a")),
        ex.summarize(fake_curve(np.array([[200.0, 110.0], [250.0, 130.0]]), "b")),
    ]
    g = summarize_gpdp([GPDPRun(0, 300.0, 1, 1.0, False, 1.0, np.zeros((50, 2)))])
    fig = plots.learning_curve_figure(s, gpdp=g)
    ax = fig.axes[0]
    assert ax.get_yscale() == "linear" and len(ax.containers) == 2  # a quartile bar per setting
    bars = ax.containers[0]  # setting "a": median 325 (q25 312.5, q75 337.5) at episode 1
    assert bars.lines[0].get_ydata()[0] == pytest.approx(325.0)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "a: median, bar = quartiles" in legend and "b: median, bar = quartiles" in legend
    assert any(x.startswith("GPDP median") for x in legend)
    assert any(x.startswith("GPDP quartiles") for x in legend)  # its range is in the legend
    assert any(x.startswith("DP optimum") for x in legend)
    assert "rad^2" in ax.get_ylabel() and ax.get_ylim()[0] < 112.4 < ax.get_ylim()[1]
    assert ax.child_axes[0].get_ylabel() == "x the DP optimum"  # the secondary axis
    fig.savefig(tmp_path / "f1.png")
    plt.close(fig)
    curve = fake_curve(np.array([[300.0, 200.0, 120.0]]))
    fig = plots.angle_figure(ex.angle_traces(curve, 0, _optimal()))
    assert len(fig.axes[0].lines) == 3 + 1 + 3  # episodes, DP, the lines at 0 and +-pi
    fig.savefig(tmp_path / "f2.png")
    plt.close(fig)
    assert (tmp_path / "f1.png").stat().st_size > 1000 and (tmp_path / "f2.png").exists()
