"""The real-time loop on a fake clock: ticks at k / hz, missed deadlines counted, latencies."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.learning import LearnerStats
from torchgpvi.presets import pendulum_agent
from torchgpvi.realtime import run_realtime


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.slept.append(dt)
        self.t += dt


def run_on(clock: FakeClock, agent, steps: int, **kw):
    """``run_realtime`` at 10 Hz on the fake clock (no warm-up or spin unless ``kw`` says)."""
    kw = {"warmup": None, "spin": 0.0, **kw}
    return run_realtime(
        PaperPendulum(), agent, 10.0, max_steps=steps, seed=0, clock=clock, sleep=clock.sleep, **kw
    )


class SlowAgent:
    """act takes 20 ms, observe 30 ms, except observe at step ``slow`` (150 ms)."""

    def __init__(self, clock: FakeClock, slow: int) -> None:
        self.clock, self.slow, self.steps, self.act_times = clock, slow, 0, []
        self.num_steps = 0

    def act(self, s, explore=True):
        self.act_times.append(self.clock.t)
        self.clock.t += 0.020
        return np.zeros(1)

    def observe(self, s, a, s1):
        self.clock.t += 0.150 if self.steps == self.slow else 0.030
        self.steps += 1


def test_ticks_on_the_clock_and_a_missed_deadline_is_counted():
    clock = FakeClock()
    agent = SlowAgent(clock, slow=3)
    ep = run_on(clock, agent, 8)
    t0 = agent.act_times[0]
    # ticks 0-3 on time; tick 3's work ends at 0.3 + 0.17 = 0.47 > 0.4: late by 70 ms,
    # tick 4 starts at once (0.47) and the clock then runs from there
    expect = [0.0, 0.1, 0.2, 0.3, 0.47, 0.57, 0.67, 0.77]
    np.testing.assert_allclose(np.array(agent.act_times) - t0, expect, atol=1e-9)
    assert ep.missed_deadlines == 1
    np.testing.assert_allclose(ep.late_ms, [0, 0, 0, 70, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(ep.act_ms, 20.0, atol=1e-6)
    np.testing.assert_allclose(ep.adopt_ms, 0.0)  # deterministic: nothing to adopt
    assert ep.observe_ms[3] == pytest.approx(150.0) and np.allclose(np.delete(ep.observe_ms, 3), 30)
    s = ep.summary()
    assert s["missed_deadlines"] == 1 and s["act_ms_p50"] == pytest.approx(20.0)
    assert math.isnan(ep.sweeps) and len(ep.trajectory) == 8


class BackgroundFake(SlowAgent):
    """A background agent: observe only records (5 ms), adoption in the slack costs 40 ms, and
    80 ms at step ``slow`` (then the tick runs late)."""

    adopt_s = (0.040, 0.080)  # an adoption's cost: usually, at step ``slow``

    def __init__(self, clock: FakeClock, slow: int) -> None:
        super().__init__(clock, slow)
        self.learner = SimpleNamespace(background=True)  # a process learner's flag
        self.learner_stats = LearnerStats(published=clock.t)
        self.adopt_flags: list[bool] = []
        self.adoptions = 0

    def observe(self, s, a, s1, adopt=True):
        self.adopt_flags.append(adopt)
        self.clock.t += 0.005
        self.num_steps += 1
        self.steps += 1

    def published(self) -> int:
        """The transitions in the learner's newest publication (here: all)."""
        return self.num_steps

    def adopt_published(self):
        n = self.published()
        self.clock.t += self.adopt_s[self.adoptions == self.slow]
        self.adoptions += 1
        self.learner_stats.transitions = n
        return True


def test_background_adoption_runs_in_the_slack_and_counts_towards_the_deadline():
    clock = FakeClock()
    agent = BackgroundFake(clock, slow=2)
    torch.set_num_threads(2)
    try:
        ep = run_on(clock, agent, 5, adopt_lead=None)
        assert torch.get_num_threads() == 2  # the loop's one thread is restored
    finally:
        torch.set_num_threads(1)
    assert agent.adopt_flags == [False] * 5  # observe only records; adoption is separate
    np.testing.assert_allclose(ep.observe_ms, 5.0, atol=1e-6)
    np.testing.assert_allclose(ep.adopt_ms, [40, 40, 80, 40, 40], atol=1e-6)
    # tick 2: 20 + 5 + 80 ms of work = 105 ms > 100 ms: one missed deadline, 5 ms late
    np.testing.assert_allclose(ep.late_ms, [0, 0, 5, 0, 0], atol=1e-6)
    s = ep.summary()
    assert s["adopt_ms_max"] == pytest.approx(80.0) and s["missed_deadlines"] == 1
    assert ep.sweeps == 0.0


class CatchingUpFake(BackgroundFake):
    """A background agent whose learner publishes transition ``k`` ``publish_s[k]`` seconds
    after it was observed; adoption costs 2 ms (30 ms at step ``slow``)."""

    adopt_s = (0.002, 0.030)

    def __init__(self, clock: FakeClock, publish_s: list[float], slow: int = -1) -> None:
        super().__init__(clock, slow)
        self.publish_s, self.observed_at, self.n_published = publish_s, [], 0
        self.adopted_at: list[tuple[float, int]] = []
        self.act_saw: list[int] = []

    def act(self, s, explore=True):
        self.act_saw.append(self.learner_stats.transitions)
        return super().act(s, explore)

    def observe(self, s, a, s1, adopt=True):
        self.observed_at.append(self.clock.t)
        super().observe(s, a, s1, adopt)

    def learner_caught_up(self):
        k = len(self.observed_at) - 1
        if self.clock.t >= self.observed_at[k] + self.publish_s[k]:
            self.n_published = k + 1
        return self.n_published >= self.num_steps

    def published(self) -> int:
        self.learner_caught_up()
        self.adopted_at.append((self.clock.t, self.n_published))
        return self.n_published


def test_adoption_before_the_tick_waits_for_the_latest_transition_until_the_lead():
    clock = FakeClock()
    # transition 0 is published 10 ms after observe, 1 after 90 ms (too late for the 25 ms
    # lead: adopted at the lead without it), 2 after 40 ms; the last one is never waited for
    agent = CatchingUpFake(clock, publish_s=[0.010, 0.090, 0.040, 1.0], slow=2)
    ep = run_on(clock, agent, 4, adopt_lead=0.025)
    t0 = agent.act_times[0]
    assert agent.adopt_flags == [False] * 4  # observe only records
    # observe of tick k ends at k/10 + 25 ms; the adoption before tick k+1 starts when the
    # transition is published, at the latest 25 ms before the tick
    starts = [t - t0 for t, _ in agent.adopted_at]
    np.testing.assert_allclose(starts[:3], [0.030, 0.175, 0.260], atol=1.5e-3)
    assert [n for _, n in agent.adopted_at[:3]] == [1, 1, 3]
    assert agent.act_saw == [0, 1, 1, 3]  # the actions' models: all but tick 2's are current
    # tick 3's adoption (30 ms from 0.260) ends at 0.290 < 0.3: in time; the final one is timed
    np.testing.assert_allclose(ep.adopt_ms, [2, 2, 30, 2], atol=1.1)
    assert ep.missed_deadlines == 0
    np.testing.assert_allclose(np.array(agent.act_times) - t0, [0.0, 0.1, 0.2, 0.3], atol=1e-9)


def test_an_adoption_past_the_tick_is_a_missed_deadline_and_moves_the_tick():
    clock = FakeClock()
    agent = CatchingUpFake(clock, publish_s=[0.060, 0.010, 0.010], slow=0)
    ep = run_on(clock, agent, 3, adopt_lead=0.0)
    t0 = agent.act_times[0]
    # the first adoption starts at 0.080 (published 60 ms after observe's start at 0.020)
    # and takes 30 ms: it ends at 0.110, 10 ms past tick 1, which then starts at 0.110
    np.testing.assert_allclose(np.array(agent.act_times) - t0, [0.0, 0.110, 0.210], atol=1.5e-3)
    assert ep.missed_deadlines == 1
    assert ep.late_ms[0] == pytest.approx(10.0, abs=1.5) and ep.late_ms[1:].max() == 0.0


def test_adopt_lead_is_checked():
    with pytest.raises(InputValidationError, match="adopt_lead"):
        run_realtime(PaperPendulum(), SlowAgent(FakeClock(), -1), 10.0, adopt_lead=-0.01)


class WarmAgent(SlowAgent):
    """act takes 1 ms and records (time, state, explore)."""

    def __init__(self, clock: FakeClock) -> None:
        super().__init__(clock, slow=-1)
        self.calls: list[tuple[float, np.ndarray, bool]] = []

    def act(self, s, explore=True):
        self.calls.append((self.clock.t, np.array(s), explore))
        self.clock.t += 0.001
        return np.zeros(1)


def test_a_greedy_warm_up_act_on_the_previous_state_runs_before_each_tick():
    clock = FakeClock()
    agent = WarmAgent(clock)
    ep = run_on(clock, agent, 4, warmup=0.005)
    t0 = agent.calls[0][0]
    times = np.array([c[0] for c in agent.calls]) - t0
    # tick 0, then (warm-up at k/10 - 5 ms, tick k) for k = 1, 2, 3
    np.testing.assert_allclose(times, [0.0, 0.095, 0.1, 0.195, 0.2, 0.295, 0.3], atol=1e-9)
    assert [c[2] for c in agent.calls] == [True, False, True, False, True, False, True]
    states = ep.trajectory.states
    for k in (1, 2, 3):  # each warm-up acts on the previous tick's state, greedily
        np.testing.assert_array_equal(agent.calls[2 * k - 1][1], states[k - 1])
        np.testing.assert_array_equal(agent.calls[2 * k][1], states[k])
    np.testing.assert_allclose(ep.act_ms, 1.0, atol=1e-6)  # the warm-up is not counted
    assert ep.missed_deadlines == 0


def test_keep_warm_repeats_the_warm_up_until_the_next_would_reach_the_tick():
    clock = FakeClock()
    agent = WarmAgent(clock)
    ep = run_on(clock, agent, 3, warmup=0.005, keep_warm=True)
    t0 = agent.calls[0][0]
    times = np.array([c[0] for c in agent.calls]) - t0
    # tick 0; then per tick k: warm-ups at k/10 - 5, -4, -3, -2 ms (each 1 ms; a fifth would
    # end within 20 % of its length before the tick), then the tick's own act
    warm = [0.095, 0.096, 0.097, 0.098, 0.1]
    expected = [0.0, *warm, *(np.array(warm) + 0.1)]
    np.testing.assert_allclose(times, expected, atol=1e-9)
    assert [c[2] for c in agent.calls] == [True] + ([False] * 4 + [True]) * 2
    for c in agent.calls[1:5]:  # greedy, on the previous tick's state
        np.testing.assert_array_equal(c[1], ep.trajectory.states[0])
    np.testing.assert_allclose(ep.act_ms, 1.0, atol=1e-6)
    assert ep.missed_deadlines == 0


def test_bad_rate_and_threads_are_rejected():
    with pytest.raises(InputValidationError, match="hz"):
        run_realtime(PaperPendulum(), SlowAgent(FakeClock(), 0), 0.0, max_steps=1)
    with pytest.raises(InputValidationError, match="threads"):
        run_realtime(PaperPendulum(), SlowAgent(FakeClock(), 0), 10.0, max_steps=1, threads=0)
    for bad in ({"warmup": -1.0}, {"spin": -0.1}):
        with pytest.raises(InputValidationError, match=next(iter(bad))):
            run_realtime(PaperPendulum(), SlowAgent(FakeClock(), 0), 10.0, max_steps=1, **bad)


def test_the_background_agent_on_the_real_clock_reports_its_learner():
    with pendulum_agent(0, background=True, value_points=20, n_actions=5) as agent:
        before = agent.learner_stats.sweeps
        ep = run_realtime(PaperPendulum(), agent, 20.0, max_steps=20, seed=0)
        s = ep.summary()
        assert (
            s["steps"] == 20 and np.isfinite(s["act_ms_p99"]) and np.isfinite(s["observe_ms_p99"])
        )
        # the sweeps are the learner's during the episode (it sweeps each batch it learns)
        assert ep.sweeps == agent.learner_stats.sweeps - before >= 1
        assert s["sweeps_per_step"] == ep.sweeps / 20 and agent.num_sweeps == 0
        # before the i-th action i transitions were observed: at most i not yet learned
        assert ep.steps_behind[0] == 0 and np.all(ep.steps_behind <= np.arange(20))
        assert np.all(ep.steps_behind >= 0) and ep.steps_behind.dtype.kind == "i"
        assert np.isfinite(ep.value_age_ms[-1])


def test_train_on_the_wall_clock_records_and_logs_the_realtime_figures():
    from torchgpvi.logging import MemoryLogger
    from torchgpvi.training import train

    log = MemoryLogger()
    with pendulum_agent(0, background=False, value_points=10, n_actions=5) as agent:
        recs = train(PaperPendulum(max_steps=5), agent, 2, hz=50.0, logger=log, seed=0)
        assert agent.learner.background  # the wall clock's pacing: run_realtime started it
        assert agent.learner_stats.transitions == agent.num_steps == 10  # nothing dropped
    assert [r.steps for r in recs] == [5, 5]
    assert all(r.realtime is not None and r.realtime["steps"] == 5 for r in recs)
    assert recs[0].as_dict()["realtime"]["hz"] == 50.0
    assert [r.as_dict()["dropped"] for r in recs] == [0, 0]
    tags = set(log.scalars)
    assert {"realtime/act_ms_p99", "realtime/missed_deadlines", "learner/dropped"} <= tags
