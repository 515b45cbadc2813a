"""The CUSUM change detector on GP^d's standardised residuals (issue 29): its false-alarm run
length against Siegmund's approximation, its delay on a shifted mean, and the monitor on the
blimp (a mass change raises an alarm, the round policy pauses the rounds, TensorBoard tags)."""

from __future__ import annotations

import numpy as np
import pytest

from torchgpvi.change_detection import (
    ChangeMonitor,
    CusumConfig,
    ResidualCusum,
    siegmund_run_length,
)
from torchgpvi.envs import Blimp
from torchgpvi.errors import InputValidationError
from torchgpvi.logging import MemoryLogger
from torchgpvi.presets import blimp_agent
from torchgpvi.rollout import rollout


def _run_lengths(cusum: ResidualCusum, z: np.ndarray) -> np.ndarray:
    for row in z:
        cusum.update(row)
    return np.diff([0, *cusum.alarms])


def test_false_alarm_run_length_matches_siegmund():
    """One output, i.i.d. N(0, 1): a two-sided CUSUM's mean run length is half a one-sided
    one's (two symmetric statistics), 469 steps at k = 0.5, h = 5."""
    rng = np.random.default_rng(0)
    cusum = ResidualCusum(1, drift=0.5, threshold=5.0)
    runs = _run_lengths(cusum, rng.standard_normal((120_000, 1)))
    expected = siegmund_run_length(0.5, 5.0) / 2
    assert expected == pytest.approx(469, rel=0.01)
    assert len(runs) > 180
    assert float(np.mean(runs)) == pytest.approx(expected, rel=0.15)


def test_a_shift_of_two_sigma_is_found_within_a_few_steps():
    rng = np.random.default_rng(1)
    delays = []
    for _ in range(200):
        cusum = ResidualCusum(2, drift=0.5, threshold=5.0)
        z = rng.standard_normal((40, 2))
        z[:, 1] += 2.0
        for t, row in enumerate(z, 1):
            if cusum.update(row):
                delays.append(t)
                break
    # drift 2 - 0.5 = 1.5 per step to cross 5: about 3.3 steps (Wald), a little more
    assert len(delays) == 200 and 3.0 <= float(np.mean(delays)) <= 5.0


def test_bad_settings_are_named():
    with pytest.raises(InputValidationError, match="drift"):
        CusumConfig(drift=0.0)
    with pytest.raises(InputValidationError, match="policy"):
        CusumConfig(policy="refit")
    with pytest.raises(InputValidationError, match="z"):
        ResidualCusum(1).update(np.array([np.nan]))


@pytest.mark.slow
def test_the_monitor_finds_a_mass_change_logs_it_and_pauses_the_rounds():
    lg = MemoryLogger()
    agent = blimp_agent(0, background=False, logger=lg)
    mon = ChangeMonitor(agent, CusumConfig(warmup=20, pause_transitions=30))
    env = Blimp(mass_change=0.026, mass_change_time=15.0)
    run = rollout(env, agent.act, learner=mon, max_steps=50, seed=0, options={"h": 2.0})
    alarms_at = [float(run.infos[i]["time"]) for i in mon.alarm_steps]
    assert len(mon.residuals) == 50
    assert any(a >= 15.0 for a in alarms_at), alarms_at
    first = next(a for a in mon.alarm_steps if run.infos[a]["time"] >= 15.0)
    assert agent.hyper.paused_until >= first + 30 - 1
    lg.dump(0)
    assert "change/cusum" in lg.scalars and "change/alarm" in lg.scalars


def test_the_monitor_scores_before_the_agent_learns_and_refuses_a_pause_it_cannot_apply():
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.presets import pendulum_agent

    lg = MemoryLogger()
    agent = pendulum_agent(0, value_points=10, n_actions=5, logger=lg)
    mon = ChangeMonitor(agent, CusumConfig(warmup=3))
    run = rollout(PaperPendulum(), agent.act, learner=mon, max_steps=12, seed=0)
    assert len(run) == 12 == agent.num_steps == mon.num_steps
    z = np.array(mon.residuals)
    assert z.shape == (12, 2) and np.isnan(z[:3]).all() and np.isfinite(z[3:]).all()
    lg.dump(0)
    assert "change/cusum" in lg.scalars and "change/alarm" in lg.scalars
    with pendulum_agent(0, value_points=10, n_actions=5, background=True) as bg:
        with pytest.raises(InputValidationError, match="^agent: the 'pause' policy"):
            ChangeMonitor(bg)
        ChangeMonitor(bg, CusumConfig(policy="none"))  # scoring alone works with any learner
