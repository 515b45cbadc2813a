"""The process learner's faults, one test each: close drains and returns, a hung learner is
noticed (wait, save, close, interpreter exit), the learner dies with its owner, transitions
observed while it is dead are kept and learned after a restart, absurd states are rejected by
name with nothing changed, and act runs at one thread while a learner process runs."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import (
    InputValidationError,
    LearnerError,
    LearnerTimeoutError,
    TorchGPVIWarning,
)
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout

SMALL = {"value_points": 20, "n_actions": 5, "train_every": 5}
pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="signals and /proc: Linux")


def transitions(seed: int, steps: int):
    rng = np.random.default_rng(seed)
    traj = rollout(PaperPendulum(), lambda s: rng.uniform(-5.0, 5.0, 1), max_steps=steps, seed=seed)
    return list(zip(traj.states[:-1], traj.actions, traj.states[1:]))


def gone_within(pid: int, seconds: float) -> bool:
    """Whether process ``pid`` no longer exists (or is a zombie) within ``seconds``."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def kill(agent) -> None:
    """SIGKILL the agent's learner process and wait until the agent can see it is dead (a
    zombie leader can show while its threads still exit)."""
    os.kill(agent.learner.pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while agent.learner._proc.proc.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)


def die_after(agent, data, n: int) -> None:
    """Learn ``data[:n]``, kill the learner, observe the rest while it is dead (its failure
    warned about once)."""
    for s, a, s1 in data[:n]:
        agent.observe(s, a, s1)
    agent.wait_learning()
    kill(agent)
    with pytest.warns(TorchGPVIWarning, match="learner failed"):
        for s, a, s1 in data[n:]:
            agent.observe(s, a, s1)


@pytest.fixture
def agent():
    a = pendulum_agent(0, background=True, **SMALL)
    yield a
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a.close()


def test_close_drains_the_queue_and_returns_within_a_second(agent):
    """With publications waiting in the learner's queue (nobody read them), close() still
    returns at once: it reads the queue while the process ends (no join deadlock)."""
    for s, a, s1 in transitions(1, 30):
        agent.observe(s, a, s1, adopt=False)  # publications pile up unread
    agent.wait_learning()
    time.sleep(0.5)  # free-time sweeps publish meanwhile
    pid = agent.learner.pid
    t0 = time.perf_counter()
    agent.close()
    took = time.perf_counter() - t0
    assert took < 1.5, took  # the 1 s, with slack for a loaded CI machine
    assert gone_within(pid, 1.0)


def test_a_hung_learner_raises_a_named_error_writes_nothing_and_is_killed(tmp_path):
    """(A 2.5 s heartbeat timeout instead of the default 5 s: the same path, sooner.)"""
    agent = pendulum_agent(0, background=True, heartbeat_timeout=2.5, **SMALL)
    for s, a, s1 in transitions(2, 10):
        agent.observe(s, a, s1)
    agent.wait_learning()
    pid = agent.learner.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        for s, a, s1 in transitions(3, 10):
            agent.observe(s, a, s1)  # never waits on the stopped process
        assert agent.num_steps == 20 and agent.learner_stats.transitions == 10
        hb = agent.config.learner.heartbeat_timeout
        t0 = time.monotonic()
        with pytest.raises(LearnerTimeoutError, match="heartbeat"):
            agent.wait_learning(timeout=60)
        assert time.monotonic() - t0 < hb + 3  # the heartbeat, not the 60 s timeout
        with pytest.raises(LearnerTimeoutError, match="heartbeat"):
            agent.learner.flush(timeout=60)  # the learner's own wait, the same
        path = tmp_path / "sub" / "agent.pt"
        with pytest.raises(LearnerTimeoutError):
            agent.save(path)
        assert not path.exists()  # no checkpoint that does not match its models
        assert agent.learner.pending == 10  # the transitions it missed are kept
        t0 = time.perf_counter()
        with pytest.warns(TorchGPVIWarning, match="10 observed transitions"):
            agent.close()  # escalates to SIGKILL: SIGTERM waits on a stopped process
        assert time.perf_counter() - t0 < 1.5
        assert gone_within(pid, 1.0)
    finally:
        if not gone_within(pid, 0):
            os.kill(pid, signal.SIGKILL)


def test_a_busy_learner_past_the_timeout_raises_a_named_timeout():
    """A live learner (heartbeat beating) that has not caught up by ``timeout``: the wait
    raises LearnerTimeoutError naming the timeout; a longer wait then succeeds."""
    with pendulum_agent(0, background=True, **{**SMALL, "train_every": 1}) as agent:
        for s, a, s1 in transitions(8, 30):
            agent.observe(s, a, s1, adopt=False)  # 30 rounds queued behind the transitions
        with pytest.raises(LearnerTimeoutError, match="did not catch up within 0.01 s") as info:
            agent.wait_learning(timeout=0.01)
        assert "heartbeat" not in str(info.value)
        agent.wait_learning()
        assert agent.learner_stats.transitions == 30 and not agent.learner_errors


def test_transitions_observed_while_the_learner_is_dead_are_learned_after_a_restart(agent):
    """Killed after 10 transitions; 20 more observed while it is dead; after
    restart_learning() the models hold all 30, the support set the in-process learner's."""
    data = transitions(4, 30)
    die_after(agent, data, 10)
    with pytest.raises(LearnerError, match="restart_learning"):
        agent.wait_learning()
    assert agent.learner.pending == 20 and agent.learner_stats.transitions == 10
    agent.restart_learning()
    agent.wait_learning()
    assert agent.learner_stats.transitions == agent.num_steps == 30
    assert agent.learner_stats.dropped == 0
    ref = pendulum_agent(0, **SMALL)
    for s, a, s1 in data:
        ref.observe(s, a, s1)
    assert torch.equal(agent.dynamics.inputs, ref.dynamics.inputs)
    assert torch.equal(agent.value.inputs, ref.value.inputs)


def test_past_the_backlog_a_dead_learner_s_oldest_transitions_are_counted_and_said_once():
    with pendulum_agent(0, background=True, max_backlog=5, **SMALL) as agent:
        kill(agent)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for s, a, s1 in transitions(5, 8):
                agent.observe(s, a, s1)
        said = [str(w.message) for w in caught if "dropped" in str(w.message)]
        assert len(said) == 1 and "learner_stats.dropped" in said[0]
        assert agent.learner_stats.dropped == 3 and agent.learner.pending == 5
        agent.restart_learning()
        agent.wait_learning()
        assert agent.learner_stats.transitions == agent.num_steps == 8  # 3 lost, 5 learned
        assert agent.learner_stats.dropped == 3


def test_stop_learning_learns_what_a_dead_learner_missed_here(agent):
    data = transitions(6, 12)
    die_after(agent, data, 4)
    agent.stop_learning()
    assert not agent.learner.background
    assert agent.num_steps == agent.learner_stats.transitions == 12
    ref = pendulum_agent(0, **SMALL)
    for s, a, s1 in data:
        ref.observe(s, a, s1)
    assert torch.equal(agent.dynamics.inputs, ref.dynamics.inputs)


def test_the_learner_is_closed_when_the_agent_is_garbage_collected():
    agent = pendulum_agent(0, background=True, **SMALL)
    pid = agent.learner.pid
    del agent
    gc.collect()
    assert gone_within(pid, 5.0)


_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    from multiprocessing import forkserver
    from torchgpvi.presets import pendulum_agent
    agent = pendulum_agent(0, background=True, value_points=20, n_actions=5)
    server = forkserver._forkserver._forkserver_pid or 0  # 0: spawned (no fork server)
    print(agent.learner.pid, server, flush=True)
    if sys.argv[1] == "stop-and-exit":
        os.kill(agent.learner.pid, signal.SIGSTOP)
        sys.exit(0)  # no close(): the interpreter must still exit
    time.sleep(120)
    """
)


def _start(mode: str) -> tuple[subprocess.Popen, int, int]:
    proc = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT, mode], stdout=subprocess.PIPE, text=True
    )
    line = proc.stdout.readline()
    learner, server = line.split()
    return proc, int(learner), int(server)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_the_learner_dies_with_its_owner(sig):
    """The learner and the fork server it was forked from (where the platform has one)."""
    owner, learner, server = _start("wait")
    try:
        if sys.platform == "linux":
            assert server > 0 and server != learner
        owner.send_signal(sig)
        owner.wait(10)
        assert gone_within(learner, 5.0), "the learner outlived its owner"
        assert not server or gone_within(server, 5.0), "the fork server outlived its owner"
    finally:
        owner.kill()
        for pid in (learner, server):
            if pid and not gone_within(pid, 0):
                os.kill(pid, signal.SIGKILL)


def test_the_interpreter_exits_with_a_hung_learner_and_no_close():
    owner, learner, server = _start("stop-and-exit")
    try:
        assert owner.wait(15) == 0
        assert gone_within(learner, 5.0)
        assert not server or gone_within(server, 5.0)
    finally:
        owner.kill()
        for pid in (learner, server):
            if pid and not gone_within(pid, 0):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("background", [False, True])
def test_an_absurd_state_is_rejected_by_name_and_changes_nothing(background):
    """theta_dot = 1e200 (finite) once killed the learner and, in-process, left the point in
    GP^d although observe raised. Now it is rejected at the boundary, naming next_state."""
    with pendulum_agent(0, background=background, **SMALL) as agent:
        data = transitions(7, 6)
        for s, a, s1 in data[:5]:
            agent.observe(s, a, s1)
        agent.wait_learning()
        before = (agent.dynamics.inputs.clone(), agent.dynamics.targets.clone())
        values = agent.value.targets.clone()
        s, a, _ = data[5]
        for arg, bad in (("next_state", np.array([0.1, 1e200])), ("state", [1e200, 0.0])):
            kw = {"state": s, "action": a, "next_state": s, arg: bad}
            with pytest.raises(InputValidationError, match=f"^{arg}: coordinate"):
                agent.observe(**kw)
        assert agent.num_steps == 5
        agent.wait_learning()
        assert torch.equal(agent.dynamics.inputs, before[0])
        assert torch.equal(agent.dynamics.targets, before[1])
        if not background:  # (a learner process sweeps GP^v in its free time meanwhile)
            assert torch.equal(agent.value.targets, values)
        agent.observe(*data[5])  # learning goes on
        agent.wait_learning()
        assert agent.learner_stats.transitions == 6 and not agent.learner_errors


@pytest.mark.parametrize("threads", [1, None])
def test_the_agent_s_calls_run_at_its_threads_and_restore_the_caller_s(monkeypatch, threads):
    """``threads=1`` (the default): act, predict and observe's learning at one thread;
    ``threads=None``: the caller's setting, except act / predict beside a learner process.
    The caller's count is restored after every call."""
    seen: list[tuple[str, int]] = []

    def spy(name):
        real = getattr(OnlineValueIteration, name)

        def wrapped(self, *args, **kwargs):
            seen.append((name, torch.get_num_threads()))
            return real(self, *args, **kwargs)

        monkeypatch.setattr(OnlineValueIteration, name, wrapped)

    spy("greedy_action")
    spy("learn_transition")
    s, a = np.array([0.1, 0.0]), np.array([1.0])
    torch.set_num_threads(2)
    try:
        with pendulum_agent(0, background=True, threads=threads, **SMALL) as agent:
            agent.act(s, explore=False)
            assert torch.get_num_threads() == 2
        assert seen == [("greedy_action", 1)]  # beside a learner process: one thread
        seen.clear()
        with pendulum_agent(0, threads=threads, **SMALL) as plain:  # in process
            plain.act(s, explore=False)
            plain.observe(s, a, s)
            assert torch.get_num_threads() == 2
        n = 1 if threads == 1 else 2
        assert seen == [("greedy_action", n), ("learn_transition", n)]
    finally:
        torch.set_num_threads(1)
