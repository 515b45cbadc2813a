"""The background learner: the same work as the deterministic mode, liveness, failures surfaced
once with control going on, restart, shutdown, checkpoints."""

from __future__ import annotations

import os
import signal
import threading
import time
import warnings

import numpy as np
import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import LearnerError, TorchGPVIError, TorchGPVIWarning
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout
from torchgpvi.testing import DTYPES, devices, tolerances

SMALL = {"value_points": 20, "n_actions": 5, "train_every": 5}


def transitions(seed: int, steps: int):
    rng = np.random.default_rng(seed)
    traj = rollout(PaperPendulum(), lambda s: rng.uniform(-5.0, 5.0, 1), max_steps=steps, seed=seed)
    return list(zip(traj.states[:-1], traj.actions, traj.states[1:]))


@pytest.fixture
def agent():
    a = pendulum_agent(0, background=True, **SMALL)
    yield a
    a.close()


@pytest.mark.parametrize("value_until", [None, 10])
def test_the_learner_does_the_deterministic_work(value_until):
    """With no free-time sweeps, and each transition waited for, the learner runs the
    synchronous observe's work per transition (its hyperparameter rounds in slices of 5 Adam
    steps): the adopted models equal the deterministic agent's — the support sets exactly, the
    targets and hyperparameters to round-off (the learner publishes between a transition and
    its round, so its factors are cached and extended at other moments). So it does where
    GP^v's hyperparameters stay fixed after the round due at 10 transitions."""
    kw = {**SMALL, "value_train_until": value_until}
    ref = pendulum_agent(0, background=False, **kw)
    lazy = pendulum_agent(0, background=True, max_sweeps=0, **kw)
    assert lazy.config.learner.round_slice == 5 < lazy.config.training.steps
    try:
        for s, a, s1 in transitions(1, 23):
            ref.observe(s, a, s1)
            info = lazy.observe(s, a, s1)
            assert info.added_dynamics is None  # decided in the learner
            lazy.wait_learning()
        assert ref.dynamics.n_trained == lazy.dynamics.n_trained >= 3  # rounds at 10, 15, 20
        assert ref.value.n_trained == lazy.value.n_trained == (4 if value_until is None else 2)
        assert lazy.learner_stats.transitions == 23 == lazy.num_steps
        for mine, theirs in ((lazy.dynamics, ref.dynamics), (lazy.value, ref.value)):
            assert torch.equal(mine.inputs, theirs.inputs)
            torch.testing.assert_close(mine.targets, theirs.targets, rtol=1e-9, atol=1e-9)
            h, g = mine.hyperparameters(), theirs.hyperparameters()
            for field in ("lengthscale", "outputscale", "noise"):
                torch.testing.assert_close(getattr(h, field), getattr(g, field), rtol=1e-9, atol=0)
        s = np.array([0.4, -1.0])
        assert np.array_equal(lazy.act(s, explore=False), ref.act(s, explore=False))
    finally:
        lazy.close()


def test_act_and_observe_never_wait_and_the_learner_keeps_sweeping(agent, monkeypatch):
    """Counted, not timed: with the learner process stopped (SIGSTOP) 30 acts and observes
    still return, and this process runs no learning step, no sweep and no round."""
    inline: list[str] = []
    monkeypatch.setattr(agent, "learn_transition", lambda *a, **k: inline.append("learn"))
    monkeypatch.setattr(agent.hyper, "after_step", lambda *a, **k: inline.append("round"))
    n0 = len(agent.value)
    infos = []

    def control() -> None:
        for s, a, s1 in transitions(2, 30):
            agent.act(s)
            infos.append(agent.observe(s, a, s1))

    os.kill(agent.learner.pid, signal.SIGSTOP)  # a learner that answers nothing
    try:
        loop = threading.Thread(target=control, daemon=True)
        loop.start()
        loop.join(60)  # a control loop that waited for the learner would still be blocked
        assert not loop.is_alive() and len(infos) == 30
        assert agent.num_steps == 30 and agent.learner_stats.transitions == 0  # none learned
    finally:
        os.kill(agent.learner.pid, signal.SIGCONT)
    assert inline == [] and agent.num_sweeps == 0  # nothing learned in this process
    assert all(i.sweeps == 0 and i.added_dynamics is None for i in infos)
    assert all(set(i.timings_ms) == {"send", "adopt", "total"} for i in infos)
    agent.wait_learning()
    stats = agent.learner_stats
    assert stats.transitions == 30 and len(agent.value) > n0
    sweeps = stats.sweeps
    time.sleep(0.5)  # free time: more sweeps (published every 50 ms)
    agent.observe(*transitions(3, 1)[0])
    agent.wait_learning()
    assert agent.learner_stats.sweeps > sweeps + 1
    assert agent.learner_stats.age_s() < 5.0
    assert torch.isfinite(agent.value.targets).all()
    with pytest.raises(TorchGPVIError, match="sweep"):
        agent.sweep()
    # observe(adopt=False) only records: the models in use change at adopt_published()
    before = agent.learner_stats.adopted
    agent.observe(*transitions(4, 1)[0], adopt=False)
    assert agent.learner_stats.adopted == before and agent.num_steps == 32
    deadline = time.monotonic() + 60
    while agent.learner_stats.transitions < 32 and time.monotonic() < deadline:
        time.sleep(0.05)
        agent.adopt_published()
    assert agent.learner_stats.transitions == 32 and agent.learner_stats.adopted > before
    assert inline == [] and agent.num_sweeps == 0  # the learner process did all the learning


def test_learner_caught_up_holds_what_it_drained_for_the_next_adoption():
    """run_realtime's pre-tick wait: learner_caught_up() drains the publications without
    adopting them; the next adopt_published() adopts them, merged with any newer ones (the
    free-time sweeps' publications carry only GP^v, so GP^d's new points come from the held)."""
    with pendulum_agent(0, background=True, max_sweeps=None, **SMALL) as agent:
        _caught_up_then_adopt(agent)


def _caught_up_then_adopt(agent) -> None:
    for s, a, s1 in transitions(6, 12):
        agent.observe(s, a, s1)
    agent.wait_learning()
    n_dyn, adopted = len(agent.dynamics), agent.learner_stats.adopted
    for s, a, s1 in transitions(7, 2):  # 14 transitions: no round falls due (every 5)
        agent.observe(s, a, s1, adopt=False)
    deadline = time.monotonic() + 60
    while not agent.learner_caught_up() and time.monotonic() < deadline:
        time.sleep(0.005)
    assert agent.learner_caught_up()
    assert agent.learner_stats.adopted == adopted and len(agent.dynamics) == n_dyn  # held only
    time.sleep(0.3)  # free-time sweeps publish GP^v alone meanwhile
    assert agent.adopt_published()
    assert agent.learner_stats.transitions == agent.num_steps == 14
    inputs = agent.dynamics.inputs.clone()
    assert len(agent.dynamics) > n_dyn  # the held publication's GP^d points
    agent.wait_learning()
    torch.testing.assert_close(agent.dynamics.inputs, inputs, rtol=0, atol=0)


def test_a_learner_failure_is_surfaced_once_and_control_goes_on(agent):
    for s, a, s1 in transitions(4, 10):
        agent.observe(s, a, s1)
    agent.wait_learning()
    targets = agent.value.targets.clone()
    # a transition the process cannot take, past the agent's checks
    agent.learner._proc.inbox.put(("transition", np.zeros(5), np.zeros(1), np.zeros(5), False))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        deadline = time.time() + 30
        steps = transitions(5, 40)
        while not agent.learner_errors and time.time() < deadline:
            agent.observe(*steps[len(caught) % 40])
            time.sleep(0.02)
        assert agent.learner_errors, "the failure never reached the agent"
        for s, a, s1 in steps[:10]:  # more steps: no second report
            a1 = agent.act(s, explore=False)
            assert a1.shape == (1,) and np.isfinite(a1).all()
            agent.observe(s, a, s1)
    ours = [w for w in caught if issubclass(w.category, TorchGPVIWarning)]
    assert len(ours) == 1 and "learner failed" in str(ours[0].message)
    assert len(agent.learner_errors) == 1 and "state" in agent.learner_errors[0]
    assert torch.equal(agent.value.targets, targets)  # the last published models stay
    with pytest.raises(LearnerError, match="restart_learning"):  # its models miss some
        agent.wait_learning()
    missed = agent.learner.pending
    assert missed > 0
    agent.restart_learning()  # learns the transitions the failed one missed, then new ones
    for s, a, s1 in transitions(6, 5):
        agent.observe(s, a, s1)
    agent.wait_learning()
    assert agent.learner.failed is None
    assert agent.learner_stats.transitions == agent.num_steps and agent.learner.pending == 0


def test_a_killed_learner_is_reported(agent):
    os.kill(agent.learner.pid, signal.SIGKILL)
    deadline = time.time() + 10
    while agent.learner.alive and time.time() < deadline:
        time.sleep(0.05)
    with pytest.warns(TorchGPVIWarning, match="learner failed"):
        agent.observe(*transitions(7, 1)[0])
    assert "exit code" in agent.learner_errors[0]
    assert agent.act(np.array([0.1, 0.0]), explore=False).shape == (1,)


def test_close_is_idempotent_and_stops_the_process():
    with pendulum_agent(0, background=True, **SMALL) as agent:
        learner = agent.learner
        assert learner.alive
        pid = learner.pid
    assert not learner.alive and not agent.learner.alive
    with pytest.raises(ProcessLookupError):  # the process is gone
        os.kill(pid, 0)
    agent.close()


def test_a_background_checkpoint_holds_what_was_learned(tmp_path, agent):
    for s, a, s1 in transitions(8, 12):
        agent.observe(s, a, s1)
    agent.save(tmp_path / "a.pt")  # waits for the learner first
    loaded = OnlineValueIteration.load(tmp_path / "a.pt", background=False)
    assert not loaded.learner.background and loaded.num_steps == 12
    assert torch.equal(loaded.value.targets, agent.value.targets)
    assert torch.equal(loaded.dynamics.inputs, agent.dynamics.inputs)


def test_a_reader_that_skips_publications_keeps_the_gps_they_carried():
    """A publication leaves out a GP unchanged since the previous one; merging keeps the
    skipped publication's GP and both lists of trainer errors."""
    from torchgpvi.learning import Publication, merge

    def pub(dynamics, value, errs):
        return Publication(dynamics, value, 1, 1, 0.0, 0, 1.0, trainer_errors=errs)

    old = pub("D1", "V1", ["e1"])
    new = merge(old, pub(None, "V2", ["e2"]))
    assert (new.dynamics, new.value, new.trainer_errors) == ("D1", "V2", ["e1", "e2"])
    assert merge(None, old) is old


def test_the_learner_keeps_up_with_a_burst_and_trains_in_slices():
    """Two episodes' transitions sent at once (rounds due every 5): the learner takes them in
    batches, drops none, runs the due rounds in slices, and a flush leaves it caught up."""
    agent = pendulum_agent(0, background=True, round_slice=2, **SMALL)
    try:
        batch = transitions(4, 50) + transitions(5, 50)
        for s, a, s1 in batch:
            agent.observe(s, a, s1)
        agent.wait_learning()
        stats = agent.learner_stats
        n = len(batch)
        assert stats.dropped == 0 and stats.transitions == n == agent.num_steps == 100
        assert agent.value.n_trained >= 1 and agent.dynamics.n_trained >= 1
        assert agent.value.n_trained <= n // 5  # due rounds merge while one runs
        assert stats.sweeps >= 1 and torch.isfinite(agent.value.targets).all()
        assert len(agent.dynamics) > 10  # the data of the whole burst
    finally:
        agent.close()


def test_background_observe_sends_numpy_checked_in_numpy_like_the_general_path():
    """A numpy transition is checked in numpy and sent as is (no tensor round trip); the
    learner learns exactly what it learns from the same transition given as lists. A rejected
    one (any of the three arguments) is named and sends nothing."""
    fast = pendulum_agent(0, background=True, max_sweeps=0, **SMALL)
    slow = pendulum_agent(0, background=True, max_sweeps=0, **SMALL)
    try:
        for s, a, s1 in transitions(6, 12):
            fast.observe(np.asarray(s), np.asarray(a), np.asarray(s1))
            slow.observe(list(s), list(a), list(s1))
            fast.wait_learning()
            slow.wait_learning()
        assert torch.equal(fast.dynamics.inputs, slow.dynamics.inputs)
        assert torch.equal(fast.value.targets, slow.value.targets)
        sent = fast.learner.sent
        ok = np.array([0.1, 0.2])
        for bad, kw in (
            ("state", {"state": np.array([np.nan, 0.0])}),
            ("action", {"action": np.array([99.0])}),
            ("next_state", {"next_state": np.array([0.0, np.inf])}),
        ):
            args = {"state": ok, "action": np.array([0.5]), "next_state": ok, **kw}
            with pytest.raises(TorchGPVIError, match=bad):
                fast.observe(**args)
        assert fast.learner.sent == sent and fast.num_steps == 12
    finally:
        fast.close()
        slow.close()


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: str(t).removeprefix("torch."))
def test_the_learner_publishes_in_the_agents_dtype_and_device(dtype, device):
    """What the learner process publishes is adopted in the agent's dtype and on its device
    (the publication travels as numpy), and equals the in-process agent's at that dtype: the
    support sets exactly, targets and hyperparameters to the dtype's accuracy."""
    kw = {**SMALL, "dtype": dtype, "device": device}
    ref = pendulum_agent(0, background=False, **kw)
    with pendulum_agent(0, background=True, max_sweeps=0, **kw) as lazy:
        for s, a, s1 in transitions(1, 12):  # rounds due at 5 and 10
            ref.observe(s, a, s1)
            lazy.observe(s, a, s1)
            lazy.wait_learning()
        assert lazy.learner_stats.transitions == 12
        assert lazy.dynamics.n_trained == ref.dynamics.n_trained >= 1  # a round was adopted
        tol = tolerances(dtype, loose=True).as_kwargs()
        for mine, theirs in ((lazy.dynamics, ref.dynamics), (lazy.value, ref.value)):
            for x in (mine.inputs, mine.targets, mine.hyperparameters().lengthscale):
                assert x.dtype == dtype and x.device.type == device
            assert torch.equal(mine.inputs, theirs.inputs)
            torch.testing.assert_close(mine.targets, theirs.targets, **tol)
            h, g = mine.hyperparameters(), theirs.hyperparameters()
            torch.testing.assert_close(h.lengthscale, g.lengthscale, **tol)
        a = lazy.act(np.array([0.4, -1.0]), explore=False)
        assert a.dtype == np.dtype(str(dtype).removeprefix("torch.")) and a.shape == (1,)
