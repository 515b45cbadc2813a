"""The learner's outbox never blocks its owner on half a message (torchgpvi.learning.channel).

A Ctrl-C of ``torchgpvi train pendulum --realtime`` once hung in ``close()``: the learner had
exited while a publication was half-written, and a ``multiprocessing.Queue`` read waits for the
rest of a message it has begun for ever (the owner holding the writing end too, no EOF came)."""

from __future__ import annotations

import multiprocessing as mp
import os
import struct
import time
from multiprocessing.connection import Connection

import numpy as np
import pytest

from torchgpvi.learning.channel import Receiver, Sender

CTX = mp.get_context("spawn")


def _half_a_message(fd: int) -> None:
    """The start of a 1 MB message (Connection's 4-byte length header, then 10 bytes)."""
    os.write(fd, struct.pack("!i", 1_000_000) + b"x" * 10)


def test_messages_come_whole_and_in_order_and_a_dead_writer_reads_as_the_end():
    reader, writer = CTX.Pipe(duplex=False)
    keep = writer.fileno()
    rx = Receiver(reader, writer)
    conn = Connection(os.dup(keep), readable=False)  # the process's copy of the writing end
    rx.started()
    big = np.arange(200_000, dtype=np.float64)  # 1.6 MB: more than a pipe holds
    tx = Sender(conn)
    for i in range(3):
        tx.put(("published", i, big + i))
    got = [rx.get(5.0) for _ in range(3)]
    assert [g[1] for g in got] == [0, 1, 2]
    assert all(np.array_equal(g[2], big + i) for i, g in enumerate(got))
    t0 = time.monotonic()
    assert rx.get(0.1) is None and time.monotonic() - t0 < 1.0  # nothing more: the timeout
    _half_a_message(conn.fileno())
    t0 = time.monotonic()
    assert rx.get(0.2) is None  # half a message: waits its timeout, not for the rest
    assert time.monotonic() - t0 < 1.0
    assert not rx.ended
    tx.close(timeout=1.0)
    conn.close()  # the process dies: end-of-file, although a message was half-written
    deadline = time.monotonic() + 5
    while not rx.ended and time.monotonic() < deadline:
        rx.get(0.05)
    assert rx.ended and rx.get(0) is None
    assert not rx._thread.is_alive()
    rx.close()


def test_a_sender_whose_owner_is_gone_stops_quietly():
    reader, writer = CTX.Pipe(duplex=False)
    reader.close()
    tx = Sender(writer)
    tx.put(("published", 0, np.zeros(100_000)))
    tx.close(timeout=5.0)  # the broken pipe ends the sending thread, nothing raised
    assert not tx._thread.is_alive()


@pytest.mark.skipif(os.name != "posix", reason="SIGSTOP")
def test_close_returns_while_the_learner_is_stopped_with_its_publications_in_flight():
    """The fault as it happened, as far as a test can time it: the learner is stopped while its
    publications are in flight (the half-message case itself is the first test)."""
    import signal
    import warnings

    from torchgpvi.envs import PaperPendulum
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.rollout import rollout

    rng = np.random.default_rng(0)
    traj = rollout(PaperPendulum(max_steps=40), lambda s: rng.uniform(-5, 5, 1), max_steps=40)
    agent = pendulum_agent(0, background=True, value_points=60, n_actions=5, train_every=5)
    for s, a, s1 in zip(traj.states[:-1], traj.actions, traj.states[1:]):
        agent.observe(s, a, s1, adopt=False)  # publications pile up, some mid-pipe
    pid = agent.learner.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        t0 = time.perf_counter()
        agent.learner.adopt()  # whatever came whole; never waits on the rest
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            agent.close()
        assert time.perf_counter() - t0 < 2.0
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
