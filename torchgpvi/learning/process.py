"""The process learner: learning in a background process, so the control loop never waits.

With ``background=True`` (the real-time pacing: :func:`~torchgpvi.realtime.run_realtime`,
``torchgpvi train pendulum --realtime HZ``) ``observe`` only sends the validated transition to a
learner process (:func:`~torchgpvi.learning.worker.learner_main`) and ``act`` answers from the
models it last published. What this side guarantees:

* **No transition is lost.** Every observed transition is kept here until models that learned
  from it are adopted. The process takes everything queued as one batch, so when it falls
  behind it skips sweeps and rounds, never data. If it dies, the transitions observed meanwhile
  are kept (at most ``learner.max_backlog``; beyond, the oldest are dropped, counted in
  ``stats.dropped`` and warned about once) and the agent's ``restart_learning()`` sends them to
  the new process.
* **Nothing hangs.** A heartbeat shared with the process tells a stopped or frozen learner
  from a busy one; :meth:`ProcessLearner.flush` raises
  :class:`~torchgpvi.errors.LearnerTimeoutError` past its timeout, or as soon as the heartbeat
  stops, instead of returning models that miss transitions. Publications come through a
  pipe that a reading thread empties (:mod:`~torchgpvi.learning.channel`): no read waits on
  half a message from a process stopped or killed while it was sending.
  :meth:`ProcessLearner.close` asks the process to stop, then terminates and finally kills
  it: it returns within about a second.
* **Nothing outlives its owner.** The process ends by itself when its owner dies (SIGTERM,
  SIGKILL: its watchdog sees it re-parented) and is closed when the agent is
  garbage-collected or the interpreter exits without ``close()``.
* **The control path keeps one torch thread.** A second intra-op thread of ``act`` waiting
  for a core the learner holds made ``act`` about twenty times slower on a 2-core CPU
  (``docs/performance.md``), so :meth:`ProcessLearner.control_threads` runs ``act`` and
  ``predict`` at one thread and restores the caller's count after each call.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import copy
import multiprocessing as mp
import sys
import threading
import time
import warnings
import weakref
from collections.abc import Iterator
from typing import Any

import numpy as np

from torchgpvi import checkpoint
from torchgpvi.errors import LearnerError, LearnerTimeoutError, TorchGPVIError, TorchGPVIWarning
from torchgpvi.learning import channel
from torchgpvi.learning.base import LearnerStats, StepInfo, at_threads
from torchgpvi.learning.worker import Publication, adopt, learner_main, merge

__all__ = ["ProcessLearner"]

_LIVE: weakref.WeakSet[_Process] = weakref.WeakSet()
_ATEXIT = False


def _close_all() -> None:
    """At interpreter exit, before multiprocessing's own hook (which would ``join`` a stopped
    process for ever): close every learner process still running."""
    for proc in list(_LIVE):
        proc.close()


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Start a spawned process without it re-running the caller's ``__main__``.

    ``spawn`` re-imports the main module in the child (to find functions defined there), which
    runs a script without an ``if __name__ == "__main__"`` guard a second time. The learner's
    entry point lives in this package, so the child does not need it: the main module's
    ``__file__`` and ``__spec__`` are hidden while the process starts. (A custom reward class
    must therefore be importable from a module, not defined in ``__main__``.)
    """
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    missing = object()
    saved = main.__dict__.get("__file__", missing), main.__dict__.get("__spec__", missing)
    main.__dict__.pop("__file__", None)
    main.__dict__["__spec__"] = None
    try:
        yield
    finally:
        for key, value in zip(("__file__", "__spec__"), saved):
            if value is missing:
                main.__dict__.pop(key, None)
            else:
                main.__dict__[key] = value


_PRELOAD = ["torchgpvi.learning.worker"]


def _context() -> Any:
    """The start method of learner processes: ``forkserver`` where the platform has it, else
    ``spawn`` (never ``fork``: unsafe with threads and CUDA).

    The fork server is a fresh interpreter, started on the first learner, that imports torch,
    GPyTorch and this package once (:func:`multiprocessing.set_forkserver_preload`; the list
    replaces one the program set for its own fork server). Each learner is then forked from
    it, so starting one does not pay those imports again (``docs/api.md``, the process
    learner; ``learner start`` in ``docs/performance.md``). It exits with its owner, and what
    it forks is re-parented then (the learner's watchdog ends it). It sees the environment of
    the moment it started: a variable such as ``CUDA_VISIBLE_DEVICES`` must be set before the
    first learner.
    """
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return mp.get_context("spawn")


class _Process:
    """The learner process, its inbox (a queue), its outbox (a :mod:`.channel` pipe) and its
    heartbeat (no reference to the agent, so that a finaliser of the agent can close it)."""

    def __init__(self, payload: dict[str, Any], threads: int, start_timeout: float) -> None:
        global _ATEXIT
        ctx = _context()
        self.inbox = ctx.Queue()
        self.outbox, writer = channel.pipe(ctx)
        self.beat = ctx.Value("d", time.monotonic(), lock=False)
        self.proc = ctx.Process(
            target=learner_main,
            args=(
                {**payload, "threads": threads},
                self.inbox,
                writer,
                self.beat,
                mp.current_process().pid,
            ),
            name="torchgpvi-learner",
            daemon=True,
        )
        self.closed = False
        self._lock = threading.Lock()
        if not _ATEXIT:  # registered after multiprocessing's hook: runs before it
            atexit.register(_close_all)
            _ATEXIT = True
        try:
            with _main_module_hidden():
                self.proc.start()
        finally:
            self.outbox.started()
        _LIVE.add(self)
        first = self.outbox.get(timeout=start_timeout)
        if first is None:
            self.close()
            raise LearnerError(f"the learner process did not start within {start_timeout} s")
        kind, _, msg = first
        if kind != "ready":
            self.close()
            raise LearnerError(f"the learner process failed to start: {msg}")

    def get(self, timeout: float | None) -> tuple[str, Any, Any] | None:
        """The next message (``None``: none within ``timeout``, or the process is gone;
        ``0``: do not wait). Never blocks longer than ``timeout`` (:mod:`.channel`)."""
        return self.outbox.get(timeout)

    def heartbeat_age(self) -> float:
        """Seconds since the process last beat."""
        return time.monotonic() - self.beat.value

    def close(self, grace: float = 0.5) -> None:
        """Stop the process (idempotent) within about ``grace + 0.3`` s: ask, then SIGTERM,
        then SIGKILL. (The outbox's reading thread keeps reading meanwhile, so the process's
        sending is never what it waits on.)"""
        with self._lock:
            if self.closed:
                return
            self.closed = True
        _LIVE.discard(self)
        try:
            if self.proc.is_alive():
                with contextlib.suppress(Exception):
                    self.inbox.put(("stop",))
                self.proc.join(grace)
            for stop in (self.proc.terminate, self.proc.kill):
                if not self.proc.is_alive():
                    break
                stop()
                self.proc.join(0.15)
        finally:
            self.inbox.cancel_join_thread()  # a dead process's unread pipe must not block exit
            self.inbox.close()
            self.outbox.close()


class ProcessLearner:
    """Learns the agent's transitions in a background process (see the module docs).

    Args:
        agent: the owning :class:`~torchgpvi.OnlineValueIteration`; the process starts from
            its current models.
        pending: ``(index, s, a, s1, constrained)`` transitions observed but not learned by
            those models (a restart's), sent to the process first.
        dropped: transitions lost before (carried over from a previous learner's stats).

    Raises:
        LearnerError: if the process does not start.
    """

    background = True

    def __init__(
        self,
        agent: Any,
        pending: collections.deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]]
        | None = None,
        *,
        learned: int | None = None,
        dropped: int = 0,
    ) -> None:
        lc = agent.config.learner
        self._agent = weakref.ref(agent)  # no cycle: dropping the agent collects it at once
        self.config = lc
        learned = agent.num_steps if learned is None else learned
        self.stats = LearnerStats(transitions=learned, sweeps=0, dropped=dropped)
        self.errors: list[str] = []
        self.failed: str | None = None
        self._reported = False
        self._warned_drop = dropped > 0
        # transitions below this index were let go uncounted (the process had them)
        self._let_go = 0
        self._held: Publication | None = None  # read by caught_up, adopted by adopt
        self._flushes = 0
        self.sent = learned  # the index of the next transition
        self.learned = learned  # transitions learned, as of the newest publication read
        self._pending: collections.deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]] = (
            collections.deque()
        )
        payload = checkpoint.payload(agent)
        payload["num_steps"] = learned  # what the models have learned from
        payload["config"] = agent.config.replace(background=False).to_dict()
        payload["reward_module"] = copy.deepcopy(agent.reward).cpu()
        payload["device"] = str(agent.device)
        payload["agent_class"] = type(agent)
        self._proc = _Process(payload, lc.threads, lc.start_timeout)
        weakref.finalize(agent, self._proc.close)
        for item in pending or ():
            self._send(*item)

    # ------------------------------------------------------------------ state
    @property
    def alive(self) -> bool:
        """Whether the process is running (and not failed)."""
        return self.failed is None and not self._proc.closed and self._proc.proc.is_alive()

    @property
    def pid(self) -> int | None:
        """The learner process's id."""
        return self._proc.proc.pid

    @property
    def backlog(self) -> int:
        """Transitions observed but not yet in published models."""
        return self.sent - self.learned

    @property
    def pending(self) -> int:
        """Transitions observed but not yet in the models in use (kept here)."""
        return len(self._pending)

    def hung(self) -> bool:
        """Whether the heartbeat has stopped for ``learner.heartbeat_timeout`` seconds."""
        return self._proc.heartbeat_age() > self.config.heartbeat_timeout

    # ---------------------------------------------------------------- observe
    def observe(
        self,
        state: Any,
        action: Any,
        next_state: Any,
        adopt: bool = True,
        constrained: bool = False,
        reward: float | None = None,
    ) -> StepInfo:
        """Validate and send one transition (never blocks; ``constrained`` travels with it);
        with ``adopt``, adopt what was published. ``reward`` is unused: an agent that learns
        the reward never starts this learner.

        Raises:
            InputValidationError: naming the bad argument; nothing changed.
        """
        agent = self._agent()
        t0 = time.perf_counter()
        s, a, s1 = agent.check_transition(state, action, next_state, numpy=True)
        self._send(agent.num_steps, s, a, s1, constrained)
        agent.num_steps += 1
        t1 = time.perf_counter()
        if adopt:
            self.adopt()
        t2 = time.perf_counter()
        timings = {"send": 1e3 * (t1 - t0), "adopt": 1e3 * (t2 - t1), "total": 1e3 * (t2 - t0)}
        for k, v in timings.items():
            agent.logger.record(f"time/{k}_ms", v)
        return StepInfo(None, None, 0.0, timings)

    def _send(
        self, index: int, s: np.ndarray, a: np.ndarray, s1: np.ndarray, constrained: bool = False
    ) -> None:
        """Keep the transition until adopted models include it; queue it if the process
        runs. Past ``max_backlog`` kept transitions the oldest is let go: still learned if the
        process has it, else lost (counted, warned once)."""
        pend = self._pending
        if len(pend) >= self.config.max_backlog:
            oldest = pend.popleft()[0]
            if not self.alive or oldest >= self.sent:
                self._drop(1)
            else:  # the process has it: lost only if it dies before publishing it
                self._let_go = oldest + 1
        pend.append((index, s, a, s1, constrained))
        if self.alive:
            self._proc.inbox.put(("transition", s, a, s1, constrained))
            self.sent = index + 1

    def _drop(self, n: int) -> None:
        self.stats.dropped += n
        agent = self._agent()
        if agent is not None:
            agent.logger.record("learner/dropped", float(self.stats.dropped))
        if not self._warned_drop:
            self._warned_drop = True
            warnings.warn(
                f"the learner is not running and more than {self.config.max_backlog} "
                "transitions waited for it: the oldest are dropped (counted in "
                "agent.learner_stats.dropped; call agent.restart_learning())",
                TorchGPVIWarning,
                stacklevel=5,
            )

    # ------------------------------------------------------------------ adopt
    def _read(self, timeout: float | None = 0) -> tuple[str, Any, Any] | None:
        """One message from the process into ``_held`` (publications merged); failures into
        :attr:`failed`."""
        msg = self._proc.get(timeout)
        if msg is None:
            return None
        kind, tag, body = msg
        if kind == "error":
            self.failed = body
        elif kind in ("published", "flushed"):
            self._held = merge(self._held, body)
            self.learned = body.transitions
        return msg

    def _poll(self) -> None:
        while self._read() is not None:
            pass
        if self.failed is None and not self._proc.closed and not self._proc.proc.is_alive():
            self.failed = f"the learner process ended (exit code {self._proc.proc.exitcode})"

    def caught_up(self) -> bool:
        """Whether the process has published models with every transition sent (or has
        failed); what it published is held for the next :meth:`adopt`. Never blocks."""
        self._poll()
        return self.failed is not None or self.learned >= self.sent

    def adopt(self) -> bool:
        """Adopt the newest publication (and any held) and prepare ``act``'s constants; report
        a failure once. Never blocks.

        Returns:
            whether new models were adopted.
        """
        agent = self._agent()
        self._poll()
        pub, self._held = self._held, None
        if pub is not None:
            for name in ("dynamics", "value"):
                state = getattr(pub, name)
                if state is not None:
                    adopt(getattr(agent, name), state)
            agent.models_adopted()
            agent.guard.divergences, agent.guard.reward_scale = pub.divergences, pub.reward_scale
            st = self.stats
            st.transitions, st.sweeps, st.published = pub.transitions, pub.sweeps, pub.time
            st.sweep_ms = pub.sweep_ms
            st.adopted += 1
            while self._pending and self._pending[0][0] < pub.transitions:
                self._pending.popleft()
            for msg in pub.trainer_errors:
                agent.hyper.report("learner", TorchGPVIError(msg))
        if self.failed is not None and not self._reported:
            self._reported = True
            self.errors.append(self.failed)
            agent.logger.record_text("errors/learner", self.failed)
            warnings.warn(
                "the background learner failed; controlling with the last published models, "
                "keeping the transitions observed meanwhile (call restart_learning() to learn "
                f"them): {self.failed.splitlines()[0]}",
                TorchGPVIWarning,
                stacklevel=4,
            )
        return pub is not None

    def flush(self, timeout: float | None = None) -> None:
        """Block until the models in use include every observed transition and the rounds
        due (``timeout``: seconds, default ``learner.flush_timeout``).

        Raises:
            LearnerError: if the learner has failed (the models in use stay; the transitions
                it missed are kept for :meth:`restart`).
            LearnerTimeoutError: past the timeout, or when the heartbeat stops (a hung
                process); nothing is adopted from a flush that did not finish.
        """
        timeout = self.config.flush_timeout if timeout is None else timeout
        self.adopt()
        if self.failed is not None:
            raise LearnerError(
                f"the learner has failed ({self.failed.splitlines()[0]}); its models miss "
                f"{self.pending} transitions: restart_learning() learns them"
            )
        self._flushes += 1
        tag = self._flushes
        self._proc.inbox.put(("flush", tag))
        deadline = time.monotonic() + timeout
        while True:
            msg = self._read(0.05)
            if msg is not None and msg[0] == "flushed" and msg[1] == tag:
                self.adopt()
                return
            if self.failed is not None or not self._proc.proc.is_alive():
                self.adopt()
                raise LearnerError(
                    f"the learner failed while flushing: {str(self.failed).splitlines()[0]}"
                )
            if self.hung():
                raise LearnerTimeoutError(
                    "the learner process has not beaten its heartbeat for "
                    f"{self._proc.heartbeat_age():.1f} s (stopped or frozen); close() kills it, "
                    "restart_learning() starts a new one with the transitions it missed"
                )
            if time.monotonic() > deadline:
                raise LearnerTimeoutError(
                    f"the learner did not catch up within {timeout} s "
                    f"({self.backlog} transitions behind)"
                )

    # ---------------------------------------------------------------- closing
    def detach(self) -> collections.deque[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """Adopt what was published, stop the process and hand over the transitions the
        models in use have not learned (a restart or a switch to the in-process learner)."""
        with contextlib.suppress(Exception):
            self.adopt()
        self._proc.close()
        pend, self._pending = self._pending, collections.deque()
        if self._let_go > self.stats.transitions:  # let go while it ran, then it died
            self._drop(self._let_go - self.stats.transitions)
        return pend

    def close(self) -> None:
        """Stop the process (idempotent, within about a second). Transitions it had not
        learned are discarded, and said once (``wait_learning()`` first keeps them)."""
        if self._proc.closed:
            return
        with contextlib.suppress(Exception):
            self.adopt()
        self._proc.close()
        if self._pending:
            warnings.warn(
                f"close(): {len(self._pending)} observed transitions were not yet learned by "
                "the background learner and are discarded (call wait_learning() before "
                "close() to keep them)",
                TorchGPVIWarning,
                stacklevel=3,
            )
            self._pending.clear()

    def control_threads(self) -> contextlib.AbstractContextManager[None]:
        """One torch intra-op thread while ``act`` / ``predict`` run (restored after)."""
        return at_threads(1)
