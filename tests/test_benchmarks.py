"""The benchmark entry point runs and writes the figures the issue asks for (not a timing test)."""

from __future__ import annotations

import json
import math

import pytest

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
    # every sweep row prints its truncation beside its time; the main job's row is measured
    for k in ("sweep_ms_paper", "sweep_ms_main_job"):
        assert figures[k + "_full_sum"] > 0 and figures[k + "_images"] in (2, 4)
        assert figures[k + "_repeated"] > 0  # a sweep on unchanged models (the kept map)
        assert 0 <= figures[k + "_truncation_rel_error"] < 1e-6
    text = capsys.readouterr().out
    assert "speed-up of the batched sweep over the loop" in text
    assert payload["machine"]["torch_threads"] == 1


def test_gradient_act_measures_time_and_the_q_gap_to_a_fine_grid(tmp_path):
    from benchmarks import gradient_act

    out = tmp_path / "grad.json"
    res = gradient_act.main(["--episodes", "0", "--states", "3", "--json", str(out)])
    assert json.loads(out.read_text())["rows"] == res["rows"]
    rows = {(r["grid_points"], r["gradient_steps"]): r for r in res["rows"]}
    assert set(rows) == {(g, k) for g in (41, 5) for k in gradient_act.STEPS}
    for (g, _), r in rows.items():
        # the 2,001-point grid is the reference optimum: no action beats it by more than its
        # spacing allows, and refinement never ends below the grid argmax
        assert r["q_gap_max"] >= -1e-3 and r["act_ms_median"] > 0
        assert r["q_gap_mean"] <= rows[(g, 0)]["q_gap_mean"] + 1e-9


def test_value_convergence_evaluates_every_way_of_converging(tmp_path):
    from benchmarks import value_convergence

    out = tmp_path / "conv.json"
    args = ["--seeds", "1", "--episodes", "1", "--sweeps", "2", "--jobs", "1", "--json", str(out)]
    (row,) = value_convergence.main(args)["rows"]
    assert json.loads(out.read_text())["rows"] == [row]
    for k in ("as learned", "+2 sweeps", "policy iteration"):
        assert row[k] >= 0.99  # no policy beats the optimum (112.353, to the DP grid)
    assert row["radius"] > 0


def test_act_gap_times_every_gap(tmp_path):
    import json

    from benchmarks import act_gap

    out = act_gap.main(["--episodes", "0", "--calls", "3", "--json", str(tmp_path / "g.json")])
    assert set(out) == set(act_gap.GAPS)
    for fig in out.values():
        assert fig["calls"] == 3 and 0 < fig["p50"] <= fig["p99"] <= fig["max"] < 1e3
    saved = json.loads((tmp_path / "g.json").read_text())
    assert saved["gaps"] == out and saved["sizes"]["dynamics"] == 0


def test_learner_costs_times_the_work_per_transition(tmp_path):
    from benchmarks import learner_costs

    out = learner_costs.main(["--episodes", "0", "--reps", "1", "--json", str(tmp_path / "c.json")])
    assert out["sweep"]["median_ms"] > 0 and out["train_every"] == 10
    rounds = [k for k in out if k.startswith("hyperparameter round")]
    assert sorted(rounds) == ["hyperparameter round, dynamics", "hyperparameter round, value"]
    assert out["per_transition_ms"] >= out["observe (deterministic, one sweep)"]["median_ms"]
    assert (tmp_path / "c.json").exists()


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


def test_realtime_curve_compares_the_two_curves_from_their_files(tmp_path, capsys):
    import json

    from benchmarks import realtime_curve
    from torchgpvi.evaluation import PENDULUM_OPTIMUM as OPT

    # 3 seeds x 2 episodes real-time; 3 seeds x 3 episodes synchronous (eviction.py's layout)
    rt = {
        "rows": [
            {"seed": s, "episode": e, "eval_error": OPT * (1.0 + 0.1 * s + 0.05 * e)}
            for s in range(3)
            for e in (1, 2)
        ]
    }
    sy = {"errors": {"informative": [[OPT * 2.0, OPT * 1.05, OPT * 1.0]] * 3}}
    (tmp_path / "rt.json").write_text(json.dumps(rt))
    (tmp_path / "sy.json").write_text(json.dumps(sy))
    out = realtime_curve.main([str(tmp_path / "rt.json"), str(tmp_path / "sy.json"), "--from", "2"])
    # real-time episode 2: ratios 1.10, 1.20, 1.30 -> median 1.20; one seed within 1.10x
    assert out["realtime"]["episodes"] == 1 and out["realtime"]["median_within"] == 0
    assert abs(out["realtime"]["worst_median"] - 1.20) < 1e-12
    assert abs(out["realtime"]["fraction_within"] - 1 / 3) < 1e-12
    assert out["synchronous"] == {
        "episodes": 2,
        "median_within": 2,
        "worst_median": 1.05,
        "fraction_within": 1.0,
    }
    assert "1/3" in capsys.readouterr().out


def test_target_odds_pools_the_files_of_a_group(tmp_path, capsys):
    import json

    from benchmarks import target_odds
    from torchgpvi.evaluation import PENDULUM_OPTIMUM as OPT

    # real-time layout: 2 seeds x 2 episodes, every seed-episode within 1.10x;
    # learning_curve.py layout: 2 seeds, one of them at 2x in episode 2
    rt = {"rows": [{"seed": s, "episode": e, "eval_error": OPT} for s in (0, 1) for e in (1, 2)]}
    lc = {"runs": [[{"eval_error": OPT}, {"eval_error": OPT * f}] for f in (1.0, 2.0)]}
    (tmp_path / "rt.json").write_text(json.dumps(rt))
    (tmp_path / "lc.json").write_text(json.dumps(lc))
    args = ["--from", "2", "--seeds", "1", "--draws", "4000", "--json", str(tmp_path / "o.json")]
    out = target_odds.main(
        [
            f"--group=good={tmp_path / 'rt.json'}",
            f"--group=both={tmp_path / 'rt.json'},{tmp_path / 'lc.json'}",
        ]
        + args
    )
    good, both = out["groups"]["good"], out["groups"]["both"]
    assert good["meets"] == 1.0 and good["seed_runs"] == 2 and good["within_fraction"] == 1.0
    assert both["seed_runs"] == 4 and both["within_fraction"] == 0.75
    assert abs(both["meets"] - 0.75) < 0.03  # one seed-run per draw: 3 of the 4 are within
    assert json.loads((tmp_path / "o.json").read_text())["groups"]["both"]["seed_runs"] == 4
    assert "good" in capsys.readouterr().out


def test_learning_curve_target_lines_from_a_known_curve():
    """The learning figures of ``learning_curve.py`` on a made-up curve of two seeds: the
    seed-episodes within 1.10x from episode 3, the episode from which the median stays within
    1.10x, the transitions until the median is within 1.05x."""
    from benchmarks import learning_curve
    from torchgpvi.experiments import pendulum as ex
    from torchgpvi.training import EpisodeRecord

    opt = learning_curve.OPTIMUM
    ratios = [[3.0, 1.2, 1.05, 1.19, 1.04], [3.0, 1.3, 1.2, 1.0, 1.06]]

    def run(seed, rs):
        recs = tuple(
            EpisodeRecord(
                episode=k + 1,
                steps=50,
                episode_return=0.0,
                eval_error=r * opt,
                n_dynamics=1,
                n_value=1,
                mean_step_ms=1.0,
                max_step_ms=1.0,
                total_steps=50 * (k + 1),
            )
            for k, r in enumerate(rs)
        )
        return ex.SeedRun("s", seed, recs, 0.0)

    curve = ex.LearningCurve(ex.Setting("s", {}), (run(0, ratios[0]), run(1, ratios[1])))
    lines = learning_curve.target_lines(curve, ex.summarize(curve, opt))
    # episodes 3-5: 1.05, 1.2 | 1.19, 1.0 | 1.04, 1.06 -> 4 of 6 within 1.10x
    assert lines[0] == "seed-episodes within 1.10x over episodes 3-5: 67 %"
    # medians: 3.0, 1.25, 1.125, 1.095, 1.05 -> within 1.10x from episode 4 on
    assert lines[1] == "median within 1.10x from episode 4 on"
    assert lines[2] == "transitions until the median is within 1.05x: 250 (episode 5)"


def test_compare_curves_reads_learning_curve_files(tmp_path, capsys):
    from benchmarks import compare_curves, learning_curve

    opt = learning_curve.OPTIMUM
    paths = []
    for k, scale in enumerate((1.0, 1.2)):
        runs = [
            [
                {"episode": e + 1, "eval_error": scale * r * opt, "total_steps": 50 * (e + 1)}
                for e, r in enumerate([3.0, 1.5, 1.08, 1.04, 1.02])
            ]
            for _ in range(3)
        ]
        args = {"first_seed": 10 * k, "set": [f"epsilon={0.1 * (k + 1):.1f}"]}
        p = tmp_path / f"c{k}.json"
        p.write_text(json.dumps({"optimum": opt, "args": args, "runs": runs}))
        paths.append(str(p))
    a, b = compare_curves.main(paths)
    assert a["seeds"] == "0-2" and b["seeds"] == "10-12" and a["settings"] == "epsilon=0.1"
    assert a["within_110_from_3"] == 1.0 and b["within_110_from_3"] == 0.0
    assert a["median_within_110_from"] == 3 and b["median_within_110_from"] is None
    assert a["transitions_to_105"] == 200 and b["transitions_to_105"] is None
    assert "epsilon=0.2" in capsys.readouterr().out


def test_gpdp_benchmark_reports_each_seed_and_the_quartiles(tmp_path):
    from benchmarks import gpdp

    out = tmp_path / "gpdp.json"
    args = ["--seeds", "2", "--states", "30", "--max-sweeps", "40", "--train-sweeps", "25"]
    res = gpdp.main([*args, "--jobs", "1", "--json", str(out)])
    runs = res["runs"]
    assert [r["seed"] for r in runs] == [0, 1]
    assert all(25 < r["sweeps"] <= 40 for r in runs)  # no stop before GP^v was fitted
    errs = sorted(r["eval_error"] for r in runs)
    assert res["summary"]["median"] == pytest.approx(sum(errs) / 2)
    assert res["summary"]["q25"] <= res["summary"]["median"] <= res["summary"]["q75"]
    saved = json.loads(out.read_text())
    assert saved["summary"] == res["summary"] and len(saved["runs"]) == 2


def test_sweep_floor_counts_the_terms_a_bounded_cutoff_must_keep():
    import math

    import numpy as np
    import torch

    from benchmarks import sweep_floor
    from torchgpvi.testing import scenario_agent

    agent, _ = scenario_agent(12, 20, 5, seed=1)
    kept, total = sweep_floor.kept_terms(agent, 1e-6, rows=7)  # blocks of 7 rows
    # brute force, written out per term: Gaussian q, support point j, image m of the angle
    with torch.no_grad():
        q = agent.q_function.backup(agent.value.inputs, agent.action_grid).q
        mu, var = agent.q_function.next_state.support_grid(agent.value, agent.action_grid)
    fv = agent.value.gp.factor()
    mu, var = mu.reshape(-1, 2).numpy(), var.reshape(-1, 2).numpy()
    X, ell2 = fv.X[0].numpy(), fv.lengthscale[0].numpy() ** 2
    sf2, alpha = float(fv.outputscale[0]), fv.alpha[0].numpy()
    M = fv.kernel_kwargs["n_images"]
    budget = 1e-6 * float(q.abs().max())
    brute = 0
    for i in range(mu.shape[0]):
        s2 = ell2 + var[i]
        c = sf2 * np.sqrt(np.prod(ell2 / s2))
        dv = mu[i, 1] - X[:, 1]
        da = (mu[i, 0] - X[:, 0] + math.pi) % (2 * math.pi) - math.pi  # wrapped
        terms = [
            agent.config.gamma
            * np.abs(alpha)
            * c
            * np.exp(-0.5 * ((da + 2 * math.pi * m) ** 2 / s2[0] + dv**2 / s2[1]))
            for m in range(-M - 1, M + 2)
        ]
        t = np.sort(np.concatenate(terms))
        brute += int((np.cumsum(t) > budget).sum())
    assert total == mu.shape[0] * len(agent.value) * (2 * M + 2)
    assert kept == brute and 0 < kept < total
    loose, _ = sweep_floor.kept_terms(agent, 1e3)
    strict, _ = sweep_floor.kept_terms(agent, 1e-12)
    assert loose == 0 and kept < strict


def test_the_simplex_projection_of_the_contraction_probe_meets_its_optimality_conditions():
    """``benchmarks/contraction_bounded.simplex_rows``: rows on the simplex, and the KKT
    conditions of the Euclidean projection (one shift ``theta`` on the support, below it off)."""
    import torch

    from benchmarks.contraction_bounded import simplex_rows, stochastic_rows

    gen = torch.Generator().manual_seed(0)
    B = torch.randn(50, 30, generator=gen, dtype=torch.float64) * 3
    P = simplex_rows(B)
    assert torch.allclose(P.sum(1), torch.ones(50, dtype=torch.float64)) and (P >= 0).all()
    for b, p in zip(B, P):
        theta = (b - p)[p > 0]
        assert torch.allclose(theta, theta[0].expand_as(theta))
        assert ((b - theta[0])[p == 0] <= 1e-12).all()
    e = torch.eye(30, dtype=torch.float64)[:5]
    assert torch.equal(simplex_rows(e), e)  # already stochastic: unchanged
    Q = stochastic_rows("positive", B)
    assert torch.allclose(Q.sum(1), torch.ones(50, dtype=torch.float64)) and (Q >= 0).all()


def test_the_barycentric_rows_of_the_contraction_probe_are_stochastic_and_keep_the_mean():
    """``benchmarks/contraction_bounded.barycentric_rows`` on a 1-D SE GP's read-out weights:
    inside the points' hull each row is stochastic and reproduces the query (every linear
    function); outside it the row falls back to the simplex projection, still stochastic."""
    import torch

    from benchmarks.contraction_bounded import barycentric_rows, simplex_rows

    X = torch.linspace(-3, 3, 25, dtype=torch.float64).unsqueeze(1)
    K = torch.exp(-0.5 * (X - X.T) ** 2 / 0.25) + 1e-4 * torch.eye(25, dtype=torch.float64)
    mu = torch.tensor([[-2.9], [0.13], [1.77], [3.5]], dtype=torch.float64)
    B = torch.linalg.solve(K, torch.exp(-0.5 * (mu - X.T) ** 2 / 0.25).T).T
    assert (B.abs().sum(1) > 1.5).all()  # the GP's rows have negative lobes
    P, ok = barycentric_rows(B, (X.T - mu).unsqueeze(-1))
    assert ok.tolist() == [True, True, True, False]
    assert (P >= 0).all() and torch.allclose(P.sum(1), torch.ones(4, dtype=torch.float64))
    assert torch.allclose((P[:3] * X.T).sum(1), mu[:3, 0], atol=1e-9)
    assert torch.equal(P[3], simplex_rows(B[3:])[0])


def test_gym_target_odds_bootstrap_the_seeds():
    import numpy as np

    from benchmarks.gym_target_odds import odds

    cps = [1000, 2000]
    # two kinds of seed: one meets both targets, one misses the first by far
    means = np.array([[-140.0, -135.0], [-540.0, -135.0]])
    res = odds(means, cps, {1000: -150.0, 2000: -145.0}, seeds=3, draws=40_000)
    # a 3-seed mean meets -150 only if all three drawn seeds are the good kind: 1/8
    assert res[">= -150 after 1000"]["p_meet"] == pytest.approx(1 / 8, abs=0.01)
    assert res[">= -145 after 2000"]["p_meet"] == 1.0
    assert res[">= -145 after 2000"]["q50"] == pytest.approx(-135.0)
