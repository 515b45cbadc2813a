"""The blimp experiments (Fig. 3, Fig. 4): measures on synthetic data, short seeded flights, and
(slow) the full learning and re-learning run."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from torchgpvi import statistics as S
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import Blimp
from torchgpvi.errors import InputValidationError
from torchgpvi.experiments import blimp as B
from torchgpvi.presets import BLIMP, blimp_agent

T = np.arange(0, 100, 0.5)  # 200 samples, dt = 0.5 s


# ------------------------------------------------------------------------------- measures
def test_recovery_time_of_a_known_excursion() -> None:
    # In band, then out from 40 s to 55 s, then in band until the end: back at 55.5 s.
    d = np.where((T >= 40) & (T <= 55), 0.3, 0.01)
    assert S.recovery_time(T, d, after=40.0, band=0.1, hold=10.0) == pytest.approx(15.5)


def test_recovery_time_needs_the_full_hold_and_ignores_short_returns() -> None:
    d = np.full_like(T, 0.3)
    d[(T >= 50) & (T < 55)] = 0.0  # 5 s inside: too short for a 10-s hold
    d[T >= 70] = 0.0
    assert S.recovery_time(T, d, after=40.0, hold=10.0) == pytest.approx(30.0)
    assert S.recovery_time(T, d, after=40.0, hold=4.0) == pytest.approx(10.0)
    # never back for long enough before the record ends
    d[T >= 95] = 0.3
    assert math.isnan(S.recovery_time(T, d, after=40.0, hold=30.0))


def test_recovery_time_is_zero_when_the_blimp_never_leaves_the_band() -> None:
    assert S.recovery_time(T, 0.05 * np.sin(T), after=40.0, band=0.1) == 0.0
    assert math.isnan(S.recovery_time(T, np.full_like(T, 0.2), after=40.0, band=0.1))


def test_settling_time_of_an_exponential_approach() -> None:
    d = 1.4 * np.exp(-T / 5.0)  # 20-s windows from t average 1.4 * 5/20 e^{-t/5} (1 - e^-4)
    t_star = -5.0 * math.log(0.1 * 20 / (1.4 * 5.0 * (1 - math.exp(-4))))
    got = S.settling_time(T, d, band=0.1, window=20.0)
    assert t_star <= got <= t_star + 0.6  # the first sample after the analytic crossing
    # a late excursion that lifts a window mean above the band moves the settling time
    d2 = d.copy()
    d2[(T >= 70) & (T < 72)] = 10.0  # any window holding one of these samples averages > 0.25
    assert S.settling_time(T, d2, band=0.1, window=20.0) == pytest.approx(72.0)
    assert math.isnan(S.settling_time(T, np.ones_like(T), band=0.1))


def test_steady_state_and_integrated_error() -> None:
    d = np.where(T < 50, -1.0, 0.2)
    assert S.steady_state_error(T, d, window=40.0) == pytest.approx(0.2)
    assert S.integrated_error(T, d, start=50.0) == pytest.approx(0.2 * 50.0)
    assert S.integrated_error(T, d) == pytest.approx(50.0 + 10.0)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: S.recovery_time(T, T[:-1], after=1.0), "d"),
        (lambda: S.recovery_time(T[::-1], T, after=1.0), "time_s"),
        (lambda: S.recovery_time(T, T, after=1.0, band=0.0), "band"),
        (lambda: S.settling_time(T, T, window=-1.0), "window"),
        (lambda: S.steady_state_error([], [], window=1.0), "time_s"),
        (lambda: B.write_csv("/tmp/x.csv", {"a": [1, 2], "b": [1]}), "columns"),
        (lambda: B.fly(Blimp(), 0, policy=lambda o: np.zeros(1)), "steps"),
        (lambda: B.fly(Blimp(), 3), "agent/policy"),
        (lambda: blimp_agent(0, background=False, projection="sometimes"), "projection"),
        (lambda: blimp_agent(0, background=False, value_points=-1), "value_points"),
        (lambda: B.run_adaptation("x.pt", flights=("projection", "wild")), "flights"),
        (lambda: B.adaptation_measures({}, change_time_s=1.0, mass_change_kg=0.02), "flights"),
        (
            lambda: B.adaptation_measures(
                {"frozen": _flight(np.zeros_like(T))},
                change_time_s=1.0,
                mass_change_kg=0.02,
                window_s=0.0,
            ),
            "window_s",
        ),
    ],
)
def test_bad_arguments_name_themselves(call, name) -> None:
    with pytest.raises(InputValidationError, match=f"^{name}"):
        call()


# ------------------------------------------------------------- the Fig. 4 failure criterion
def _flight(d: np.ndarray, time: np.ndarray = T) -> B.Flight:
    """A hand-made flight with true distance ``d`` to the 2-m goal."""
    n = time.shape[0]
    return B.Flight(
        time=time,
        altitude=2.0 - d,
        velocity=np.zeros(n),
        observations=np.zeros((n, 2)),
        actions=np.zeros(n),
        extra_mass=np.where(time >= 40.0, 0.02, 0.0),
        n_dynamics=np.arange(n),
        n_value=np.full(n, 100),
        step_ms=np.zeros(n),
        goal_altitude=2.0,
    )


def test_the_failure_criterion_on_hand_made_flights() -> None:
    t = np.arange(0.0, 160.0, 0.5)  # 320 samples; the last 40 s are t = 120.0 ... 159.5
    # frozen: 0.02 m before the change, then sinks to 0.5 m below the goal and stays there
    frozen = np.where(t < 40, 0.02, np.minimum(0.5, 0.02 + 0.024 * (t - 40)))
    # with eq. 9: 0.4 m off for 30 s, then within 0.05 m
    learned = np.where(t < 40, -0.03, np.where(t < 70, 0.4, 0.05))
    # without: 0.3 m off until 119.5 s, 0.09 m over exactly the last 40 s (the window edge)
    edge = np.where(t < 40, 0.01, np.where(t <= 119.5, 0.3, 0.09))
    res = B.adaptation_measures(
        {
            "frozen": _flight(frozen, t),
            "projection": _flight(learned, t),
            "no_projection": _flight(edge, t),
        },
        change_time_s=40.0,
        mass_change_kg=0.02,
    )
    assert res.window_s == B.STEADY_WINDOW_S == 40.0 and res.threshold_m == 0.2
    assert res.steady_before_m["frozen"] == pytest.approx(0.02)
    assert res.steady_before_m["projection"] == pytest.approx(0.03)
    assert res.steady_after_m["frozen"] == pytest.approx(0.5)
    assert res.steady_after_m["projection"] == pytest.approx(0.05)
    assert res.steady_after_m["no_projection"] == pytest.approx(0.09)
    assert res.failed == {
        "frozen": True,
        "projection": False,
        "no_projection": False,
        "fixed_hyperparameters": False,  # not flown
    }
    assert res.frozen_fails
    assert math.isnan(res.recovery_s["frozen"])
    assert res.recovery_s["projection"] == pytest.approx(30.0)  # |d| <= 0.1 from 70 s on
    assert res.recovery_s["no_projection"] == pytest.approx(80.0)  # within 0.1 m from 120 s on
    assert math.isnan(res.steady_after_m["fixed_hyperparameters"])
    assert res.offset_m["frozen"] == pytest.approx(0.5)
    assert res.n_dynamics == {"frozen": 319, "projection": 319, "no_projection": 319}
    # just above the threshold fails, the threshold itself does not
    over = B.adaptation_measures(
        {"frozen": _flight(np.where(t < 40, 0.0, 0.2001), t)},
        change_time_s=40.0,
        mass_change_kg=0.02,
    )
    assert over.frozen_fails and over.steady_before_m["frozen"] == 0.0
    at = B.adaptation_measures(
        {"frozen": _flight(np.where(t < 40, 0.0, 0.2), t)}, change_time_s=40.0, mass_change_kg=0.02
    )
    assert not at.frozen_fails
    s = res.summary()
    assert s["frozen_fails"] is True and math.isnan(s["recovery_s_frozen"])
    assert s["recovery_s"] == pytest.approx(30.0)
    assert s["steady_after_m"]["frozen"] == pytest.approx(0.5)


def test_the_adaptation_table_counts_seeds() -> None:
    t = np.arange(0.0, 160.0, 0.5)
    good = _flight(np.where(t < 40, 0.0, np.where(t < 60, 0.5, 0.0)), t)
    bad = _flight(np.where(t < 40, 0.0, 0.5), t)
    floor = _flight(np.where(t < 40, 0.0, np.minimum(2.0, 0.1 * (t - 40))), t)  # lands at 60 s
    runs = [
        B.adaptation_measures(
            {"frozen": bad, "projection": good}, change_time_s=40.0, mass_change_kg=0.02
        ),
        B.adaptation_measures(
            {"frozen": bad, "projection": floor}, change_time_s=40.0, mass_change_kg=0.02
        ),
    ]
    # through JSON, as the results file has it (nan -> null)
    results = {"seeds": [4, 5], "adaptation": {"per_seed": [r.summary() for r in runs]}}
    results = json.loads(json.dumps(results).replace("NaN", "null"))
    text = B.adaptation_table(results)
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert rows["| eq. 9 (the paper)"].startswith("| eq. 9 (the paper) | 1/2 | 1/2 | never |")
    assert rows["| frozen (no learning)"].startswith("| frozen (no learning) | 0/2 | 2/2 | never |")
    # steady-state errors: median (min-max) over the seeds; the floor at d = 2 m
    assert "| 0.000 (0.000-0.000) | 1.000 (0.000-2.000) | 1/2 |" in rows["| eq. 9 (the paper)"]
    assert "| 0.500 (0.500-0.500) | 0/2 |" in rows["| frozen (no learning)"]
    assert "| 4 | 20.0 / 0.000 | never / 0.500 |" in text
    assert "| 5 | never / 2.000 | never / 0.500 |" in text
    assert "without eq. 9" not in text  # not flown
    assert text.startswith("+20 g at 40 s, 2 seeds (4-5)")


# --------------------------------------------------------------------------------- preset
def test_blimp_agent_follows_the_paper() -> None:
    agent = blimp_agent(3, background=False)
    assert len(agent.value) == BLIMP.value.preload == 100
    assert agent.action_grid.shape == (41, 1)
    assert np.allclose(np.diff(agent.action_grid[:, 0].numpy()), 0.05)
    assert agent.config.dynamics.nu == 0.04
    # GP^d's budget (the paper ended with 69 points; measured in docs/experiments.md)
    assert (agent.config.dynamics.budget, agent.config.dynamics.eviction) == (100, "informative")
    assert agent.dynamics.projection == "posterior"
    pts = agent.value.inputs.numpy()
    assert pts[:, 0].min() >= -1.0 and pts[:, 0].max() <= 2.0 and np.abs(pts[:, 1]).max() <= 0.5
    # reward -d^2 of the next state, whatever the velocity
    r = agent.reward(agent.value.inputs[:2])
    assert np.allclose(r.numpy(), -(pts[:2, 0] ** 2))
    # same seed, same value states; another seed, others
    assert np.array_equal(blimp_agent(3, background=False).value.inputs.numpy(), pts)
    assert not np.array_equal(blimp_agent(4, background=False).value.inputs.numpy(), pts)
    assert blimp_agent(3, background=False, projection="none").dynamics.projection == "none"


# -------------------------------------------------------------------------------- flights
def test_fly_records_a_continuous_seeded_run() -> None:
    env = Blimp(max_steps=5)  # the flight ignores the truncation after 5 steps
    f = B.fly(env, 12, policy=lambda o: np.array([1.0]), seed=2, start_h=1.0)
    assert len(f) == 12
    assert np.allclose(f.time, 0.5 * np.arange(12))
    assert f.altitude[0] == 1.0 and f.velocity[0] == 0.0
    assert np.all(np.diff(f.altitude) > 0)  # full thrust climbs
    assert f.observations.shape == (12, 2) and np.all(f.actions == 1.0)
    assert np.allclose(f.d, 2.0 - f.altitude)
    g = B.fly(env, 12, policy=lambda o: np.array([1.0]), seed=2, start_h=1.0)
    assert np.array_equal(f.observations, g.observations)
    with pytest.raises(ValueError):
        f.altitude[0] = 3.0


def test_a_short_learning_flight_grows_the_dynamics_support_set() -> None:
    agent = blimp_agent(0, background=False)
    f = B.fly(Blimp(), 30, agent=agent, seed=0, start_h=0.6)
    assert f.n_dynamics[-1] == len(agent.dynamics) > 10
    assert np.all(np.diff(f.n_dynamics) >= 0)
    assert f.n_value[0] >= 100
    assert np.all(np.abs(f.actions) <= 1.0)
    # the value update of 100 points takes milliseconds (paper: 0.25 s on a 1.6 GHz laptop)
    assert 0.0 < B.value_update_seconds(agent, repeats=3) < 1.0


def test_adaptation_without_projection_leaves_the_targets_alone(tmp_path) -> None:
    ck = tmp_path / "agent.pt"
    res = B.run_online_learning(ck, seed=1, duration_s=8.0)
    assert res.n_dynamics == int(res.flight.n_dynamics[-1]) and ck.exists()
    assert np.array_equal(res.baseline.time, res.flight.time)
    ad = B.run_adaptation(ck, seed=1, duration_s=6.0, change_time_s=2.0)
    flights = ad.flights
    assert set(flights) == set(B.ADAPTATION_FLIGHTS)
    for f in flights.values():
        assert np.array_equal(f.extra_mass > 0, f.time >= 2.0)
        assert f.altitude[0] == 2.0
    # frozen: nothing learned; the learning flights add points
    assert flights["frozen"].n_dynamics[-1] == res.n_dynamics
    assert flights["projection"].n_dynamics[-1] > res.n_dynamics
    # same start and same noise: identical until the first projected observation changes GP^d
    assert flights["projection"].actions[0] == flights["no_projection"].actions[0]
    # the checkpoint's hyperparameters kept: learns the data, but no hyperparameter round
    assert flights["fixed_hyperparameters"].n_dynamics[-1] > res.n_dynamics
    s = ad.summary()
    assert {
        "recovery_s",
        "recovery_s_without_projection",
        "recovery_s_frozen",
        "recovery_s_fixed_hyperparameters",
        "steady_before_m",
        "steady_after_m",
        "failed",
        "iae_ms",
    } <= s.keys()
    assert s["mass_change_kg"] == B.MASS_CHANGE_KG == 0.025
    for name, f in flights.items():
        assert s["steady_after_m"][name] == pytest.approx(np.mean(np.abs(f.d)))  # 6 s < 40 s
        assert s["failed"][name] == (s["steady_after_m"][name] > 0.2)
    # explore=False: the frozen flight takes the greedy action of every observation
    greedy = B.run_adaptation(
        ck, seed=1, duration_s=4.0, change_time_s=2.0, flights=("frozen",), explore=False
    ).flights["frozen"]
    agent = OnlineValueIteration.load(ck)
    expected = [agent.act(o, explore=False)[0] for o in greedy.observations]
    assert np.array_equal(greedy.actions, expected)


def test_csv_columns_and_round_trip(tmp_path) -> None:
    path = tmp_path / "x.csv"
    B.write_csv(path, {"time_s": [0.0, 0.5], "n": np.array([3, 4])})
    rows = list(csv.reader(path.open()))
    assert rows == [["time_s", "n"], ["0", "3"], ["0.5", "4"]]


# ------------------------------------------------------------------------------ the paper
@pytest.mark.slow
def test_the_agent_learns_to_hold_two_metres_and_the_mass_change_defeats_the_frozen_policy(
    tmp_path,
):
    ck = tmp_path / "agent.pt"
    res = B.run_online_learning(ck, seed=0, duration_s=180.0)
    assert res.steady_state_error_m < 0.1
    assert res.settling_time_s < 120.0
    assert res.mean_error_to_baseline_m < 0.1
    assert res.n_dynamics <= 100  # the preset's budget
    ad = B.run_adaptation(ck, seed=0, flights=("frozen",))
    # the default change needs adaptation: the frozen policy does not hold 2 m any more ...
    assert ad.frozen_fails and math.isnan(ad.recovery_s["frozen"])
    f = ad.flights["frozen"]
    assert ad.steady_before_m["frozen"] < 0.1
    # ... although it pushes harder (the feedback's "increased throttle")
    late = f.time >= f.time[-1] - 40.0
    before = (f.time >= 10.0) & (f.time < 40.0)
    assert np.mean(f.actions[late]) > np.mean(f.actions[before]) + 0.3


def test_fig4_draws_every_flight_with_its_own_style() -> None:
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from torchgpvi import plots

    t = np.arange(0.0, 160.0, 0.5)
    flights = {
        name: _flight(np.full(t.shape, 0.01 * i), t) for i, name in enumerate(B.ADAPTATION_FLIGHTS)
    }
    fig = plots.fig4_figure(
        B.adaptation_measures(flights, change_time_s=40.0, mass_change_kg=0.025)
    )
    lines = fig.axes[0].get_lines()[: len(flights)]
    assert len({ln.get_linestyle() for ln in lines}) == len(flights) == 4
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "eq. 9, hyperparameters kept" in legend and len(legend) == 4
    # the thrust panel: each flight's commands as a 2 s moving average, in its colour
    f = flights["frozen"]
    y = fig.axes[1].get_lines()[2].get_ydata()
    u = np.asarray(f.actions, float).reshape(len(t), -1)[:, 0]
    expect = [u[max(0, i - 3) : i + 1].mean() for i in range(len(u))]  # 4 steps of 0.5 s
    np.testing.assert_allclose(y, expect)
    assert fig.axes[1].get_lines()[2].get_color() == lines[2].get_color()
    assert "moving average" in fig.axes[1].get_ylabel()
