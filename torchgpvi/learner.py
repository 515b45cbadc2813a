"""The background learner: Algorithm 1's learning in another process, so control never waits.

In background mode (``AgentConfig.background``) the agent in the control process only acts and
records: :meth:`~torchgpvi.OnlineValueIteration.observe` sends the transition to a learner
process and returns. The learner holds a deterministic copy of the agent (the same code as the
synchronous mode: add or project, GP^v additions, sweeps, hyperparameter rounds every
``training.every`` transitions). It takes the queued transitions as a batch (one set of sweeps
per batch, so it keeps up however long a round took), runs the rounds in slices of
``learner.round_slice`` Adam steps with the transitions that arrive meanwhile in between, and in
the remaining time runs further sweeps (at most ``learner.max_sweeps`` between two batches;
:func:`_learner_main`). After each batch of work it *publishes* the
models act needs — both GPs' support data, hyperparameters and Cholesky factors — which the
control process adopts at its next ``observe`` without factorising anything
(:meth:`~torchgpvi.gp.GaussianProcess.adopt`).

Why a process and not a thread: measured on this project's 2-core CPU (``docs/performance.md``),
a sweeping thread in the same interpreter made every ``act`` about half as slow again (the
interpreter lock), a separate process cost ``act`` nothing.

Failures: an exception in the learner ends it; its message reaches the control process, which
warns once (:class:`~torchgpvi.errors.TorchGPVIWarning`), records it in ``learner_errors`` and
keeps controlling with the last published models until ``restart_learning()``. A learner process
that dies without a message (killed) is reported the same way. Hyperparameter-round failures
inside the learner are forwarded and reported once each, as in the synchronous mode.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import queue
import sys
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchgpvi.errors import TrainerError
from torchgpvi.gp.factor import Factor

__all__ = ["BackgroundLearner", "GPState", "Publication"]


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().copy()


@dataclass
class GPState:
    """One GP as published, as numpy arrays (pickled by value: torch would share each tensor's
    storage through a file descriptor, which costs milliseconds per tensor).

    Attributes:
        inputs: ``n x d``; targets: ``n x k``.
        hyperparameters: the GP's ``state_dict``.
        factor: the :class:`~torchgpvi.gp.factor.Factor`'s fields (``L``, ``alpha``, ...).
        counters: added, projected, evicted, trained.
        version: the GP's data version and hyperparameter count when published.
    """

    inputs: np.ndarray
    targets: np.ndarray
    hyperparameters: dict[str, np.ndarray]
    factor: dict[str, Any]
    counters: tuple[int, int, int, int]
    version: tuple[int, int] = (0, 0)


@dataclass
class Publication:
    """What the learner publishes after a batch of work.

    Attributes:
        dynamics, value: the two GPs (``None``: unchanged since the previous publication).
        transitions: transitions the learner has processed so far.
        sweeps: sweeps it has done so far (those of ``observe`` included).
        time: ``time.monotonic()`` when the values were computed (system-wide on Linux and
            macOS, so the control process can age them).
        divergences: sweeps its value guard found diverging, so far.
        reward_scale: its guard's largest ``|I_R|``.
        trainer_errors: hyperparameter-round failures since the last publication (messages).
        sweep_ms: wall time of its last free-time sweep (ms).
    """

    dynamics: GPState | None
    value: GPState | None
    transitions: int
    sweeps: int
    time: float
    divergences: int
    reward_scale: float
    trainer_errors: list[str] = field(default_factory=list)
    sweep_ms: float = float("nan")


_FACTOR_TENSORS = ("L", "alpha", "lengthscale", "outputscale", "noise", "prior_var")
_FACTOR_PLAIN = ("jitter", "generation", "periodic", "period", "n_images")


def _gp_state(ogp: Any) -> GPState:
    gp = ogp.gp
    with torch.no_grad():
        f = gp.factor()
    factor = {name: _np(getattr(f, name)) for name in _FACTOR_TENSORS}
    factor.update({name: getattr(f, name) for name in _FACTOR_PLAIN})
    return GPState(
        inputs=_np(gp.inputs),
        targets=_np(gp.targets),
        hyperparameters={k: _np(v) for k, v in gp.state_dict().items()},
        factor=factor,
        counters=(ogp.n_added, ogp.n_projected, ogp.n_evicted, ogp.n_trained),
        version=_version(ogp),
    )


def _version(ogp: Any) -> tuple[int, int]:
    return (ogp.data_version, ogp.n_trained)


def adopt(ogp: Any, state: GPState) -> None:
    """Make the control process's copy ``ogp`` (an ``OnlineGP``) hold a published GP (its
    hyperparameters are loaded only when they changed)."""
    gp = ogp.gp
    kw = {"dtype": gp.dtype, "device": gp.device}
    if state.counters[3] != ogp.n_trained:
        hyper = {
            k: torch.from_numpy(v).to(device=gp.device) for k, v in state.hyperparameters.items()
        }
        gp.load_state_dict(hyper)
    inputs = torch.from_numpy(state.inputs).to(**kw)
    fields = {name: torch.from_numpy(state.factor[name]).to(**kw) for name in _FACTOR_TENSORS}
    fields.update({name: state.factor[name] for name in _FACTOR_PLAIN})
    k = fields["L"].shape[0]
    factor = Factor(X=inputs.unsqueeze(0).expand(k, *inputs.shape), **fields)
    gp.adopt(inputs, torch.from_numpy(state.targets).to(**kw), factor)
    ogp.n_added, ogp.n_projected, ogp.n_evicted, ogp.n_trained = state.counters


def _publication(
    agent: Any, transitions: int, sweeps: int, errors: list[str], ms: float, last: dict
) -> Publication:
    """The agent's models as a :class:`Publication`; a GP whose version is ``last``'s is left
    out (``None``), and ``last`` is updated."""
    states = {}
    for name in ("dynamics", "value"):
        ogp = getattr(agent, name)
        v = _version(ogp)
        states[name] = None if last.get(name) == v else _gp_state(ogp)
        last[name] = v
    return Publication(
        dynamics=states["dynamics"],
        value=states["value"],
        transitions=transitions,
        sweeps=sweeps,
        time=time.monotonic(),
        divergences=agent.guard.divergences,
        reward_scale=agent.guard.reward_scale,
        trainer_errors=errors,
        sweep_ms=ms,
    )


def merge(older: Publication | None, newer: Publication) -> Publication:
    """``newer`` with what it leaves out taken from ``older``: a GP unchanged since the
    previous publication is ``None`` in the newer one, so a reader that skips a publication
    (it takes only the newest of several) must keep the older one's GP; trainer errors of both.
    """
    if older is None:
        return newer
    for name in ("dynamics", "value"):
        if getattr(newer, name) is None:
            setattr(newer, name, getattr(older, name))
    newer.trainer_errors = older.trainer_errors + newer.trainer_errors
    return newer


_PUBLISH_EVERY_S = 0.05  # between publications of extra sweeps (transitions publish at once)


def _drain(inbox: Any, block: bool) -> list[Any]:
    """Everything queued; waits up to 0.5 s for the first item if ``block``."""
    items: list[Any] = []
    try:
        items.append(inbox.get(block=block, timeout=0.5) if block else inbox.get_nowait())
        while True:
            items.append(inbox.get_nowait())
    except queue.Empty:
        pass
    return items


def _learner_main(payload: dict[str, Any], inbox: Any, outbox: Any) -> None:
    """The learner process: rebuild the agent from ``payload`` (deterministic mode), then learn
    from the transitions in ``inbox`` and publish to ``outbox`` until told to stop.

    Its work, by priority: (1) the queued transitions, all of them at once (each added or
    projected, then one set of ``config.sweeps`` sweeps for the batch), published at once;
    (2) the hyperparameter round due every ``training.every`` transitions, in slices of
    ``learner.round_slice`` Adam steps, so that transitions arriving meanwhile wait at most
    one slice (rounds that fall due while one runs are merged into the next); (3) extra
    sweeps, at most ``learner.max_sweeps`` between two batches. A flush finishes the round
    in progress and a due one before it answers, so models waited for have had the
    hyperparameter rounds the deterministic mode would have run.
    """
    try:
        import warnings

        from torchgpvi import checkpoint
        from torchgpvi.agent import OnlineValueIteration

        torch.set_num_threads(payload.pop("threads"))
        warnings.simplefilter("ignore")  # reported through the publications instead
        agent = checkpoint.restore(OnlineValueIteration, payload)
        lc = agent.config.learner
        max_sweeps, every = lc.max_sweeps, agent.config.training.every
        transitions = sweeps = extra = reported = 0
        sweeps0 = agent.num_sweeps
        tol = agent.config.sweep_tolerance
        converged = False  # (with a tolerance) swept to it since the models last changed
        rounds_started = agent.num_steps // every
        round_gen: Any = None  # the hyperparameter round in progress (a generator)
        sweep_ms, last_pub = float("nan"), 0.0
        published: dict[str, tuple[int, int]] = {}
        outbox.put(("ready", None))

        def advance(to_end: bool) -> bool:
            """One slice of the round in progress (or all of it); True when it ended."""
            nonlocal round_gen
            try:
                while True:
                    next(round_gen)
                    if not to_end:
                        return False
            except StopIteration:
                round_gen = None
                return True

        def start_round() -> None:
            nonlocal round_gen, rounds_started
            rounds_started = agent.num_steps // every
            round_gen = agent.hyper.round_iter(
                lc.round_slice or agent.config.training.steps,
                agent.config.training.due_point(agent.num_steps),
            )

        while True:
            due = agent.num_steps // every > rounds_started
            sweepable = (
                len(agent.value) > 0
                and (max_sweeps is None or extra < max_sweeps)
                and not converged
            )
            idle = round_gen is None and not due and not sweepable
            items = _drain(inbox, block=idle)
            if any(item[0] == "stop" for item in items):
                break
            moved = [item for item in items if item[0] == "transition"]
            flush = any(item[0] == "flush" for item in items)
            ended = False
            if moved:  # (1) every queued transition, one set of sweeps for the batch
                last = len(moved) - 1
                for i, (_, s, a, s1) in enumerate(moved):
                    agent._learn(
                        agent._state(s, "state"),
                        agent._action(a),
                        agent._state(s1, "next_state"),
                        sweeps=agent.config.sweeps if i == last else 0,
                        train=False,
                    )
                transitions += len(moved)
                extra = 0
                converged = tol > 0  # with a tolerance _learn swept to it (or its guard)
            elif round_gen is not None:  # (2) a slice of the round in progress
                ended = advance(to_end=False)
            elif due:
                start_round()
                ended = advance(to_end=False)
            elif sweepable:  # (3) free time: one more sweep towards the current values
                t0 = time.perf_counter()
                if tol > 0:  # new models (a round ended): sweep to the tolerance, then rest
                    done = agent._sweeps_to_tolerance(agent.config.sweep_limit)
                    converged = True
                else:
                    agent.sweep(repeated=max_sweeps is None or max_sweeps > 1)
                    done = 1
                sweep_ms = 1e3 * (time.perf_counter() - t0) / max(done, 1)
                extra += 1
            if ended:
                converged = False  # new hyperparameters: new values to converge to
            if flush:  # finish the round in progress and a due one, then answer
                if round_gen is not None:
                    ended = advance(to_end=True) or ended
                if agent.num_steps // every > rounds_started:
                    start_round()
                    ended = advance(to_end=True) or ended
            errs = [str(e) for e in agent.trainer_errors[reported:]]
            reported = len(agent.trainer_errors)
            now = time.monotonic()
            extra_due = extra and now - last_pub >= _PUBLISH_EVERY_S
            if flush or moved or ended or errs or extra_due:
                agent.guard.flush(agent.logger)  # free-time sweeps' divergences, counted
                sweeps = agent.num_sweeps - sweeps0
                pub = _publication(agent, transitions, sweeps, errs, sweep_ms, published)
                outbox.put(("flushed" if flush else "published", pub))
                last_pub = now
    except BaseException as exc:  # reported, never swallowed
        outbox.put(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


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


class BackgroundLearner:
    """The control process's handle on the learner process.

    Args:
        payload: the agent's state as plain data (what a checkpoint holds), to rebuild the
            learner's copy from.
        threads: torch intra-op threads of the learner process.
        start_timeout: seconds to wait for the process to start (importing torch takes a few).
        max_backlog: transitions that may wait for the learner; beyond, new ones are dropped
            (counted in :attr:`dropped`) rather than letting the queue and its memory grow.

    Raises:
        TrainerError: if the process does not start.
    """

    def __init__(
        self,
        payload: dict[str, Any],
        *,
        threads: int = 1,
        start_timeout: float = 60.0,
        max_backlog: int = 1000,
    ) -> None:
        ctx = mp.get_context("spawn")  # fork is unsafe with threads and CUDA
        self._inbox = ctx.Queue()
        self._outbox = ctx.Queue()
        self._proc = ctx.Process(
            target=_learner_main,
            args=({**payload, "threads": threads}, self._inbox, self._outbox),
            name="torchgpvi-learner",
            daemon=True,
        )
        with _main_module_hidden():
            self._proc.start()
        self.failed: str | None = None
        self.reported = False
        self.closed = False
        self.max_backlog = max_backlog
        self.sent = 0  # transitions queued
        self.learned = 0  # transitions learned, as of the newest publication seen
        self.dropped = 0  # transitions not queued: the backlog was full
        try:
            kind, msg = self._outbox.get(timeout=start_timeout)
        except queue.Empty:
            self.close()
            raise TrainerError(
                f"the learner process did not start within {start_timeout} s"
            ) from None
        if kind != "ready":
            self.close()
            raise TrainerError(f"the learner process failed to start: {msg}")

    @property
    def alive(self) -> bool:
        """Whether the process is running."""
        return not self.closed and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        """The learner process's id."""
        return self._proc.pid

    @property
    def backlog(self) -> int:
        """Transitions queued but not yet learned from (as of the newest publication)."""
        return self.sent - self.learned

    def send(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> bool:
        """Queue one transition (``d``, ``da``, ``d`` numpy arrays); never blocks.

        Returns:
            whether it was queued (not when the learner failed or the backlog is full).
        """
        if self.failed is not None or self.closed:
            return False
        if self.backlog >= self.max_backlog:
            self.dropped += 1
            return False
        self._inbox.put(("transition", state, action, next_state))
        self.sent += 1
        return True

    def latest(self) -> Publication | None:
        """The newest publication since the last call (``None`` if none), holding the GPs of
        the ones it supersedes (:func:`merge`); never blocks.

        A failure of the process is stored in :attr:`failed` (its message)."""
        newest = None
        while True:
            try:
                kind, msg = self._outbox.get_nowait()
            except queue.Empty:
                break
            except (EOFError, OSError):  # the queue's pipe went away with the process
                break
            if kind == "error":
                self.failed = msg
            elif kind in ("published", "flushed"):
                newest = merge(newest, msg)
                self.learned = msg.transitions
        if self.failed is None and not self.closed and not self._proc.is_alive():
            self.failed = f"the learner process ended (exit code {self._proc.exitcode})"
        return newest

    def flush(self, timeout: float = 60.0) -> Publication | None:
        """Wait until every queued transition is learned from and published; the newest
        publication (``None`` if the learner has failed or did not answer in time)."""
        if self.failed is not None or self.closed:
            return None
        self._inbox.put(("flush",))
        deadline = time.monotonic() + timeout
        newest: Publication | None = None
        while time.monotonic() < deadline:
            try:
                kind, msg = self._outbox.get(timeout=min(0.5, max(deadline - time.monotonic(), 0)))
            except queue.Empty:
                if not self._proc.is_alive():
                    self.failed = f"the learner process ended (exit code {self._proc.exitcode})"
                    return None
                continue
            if kind == "error":
                self.failed = msg
                return None
            newest = merge(newest, msg)  # the GPs of publications read on the way
            self.learned = msg.transitions
            if kind == "flushed":
                return newest
        return None

    def close(self, timeout: float = 10.0) -> None:
        """Stop the process (idempotent): ask it to stop, wait, then terminate."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._proc.is_alive():
                self._inbox.put(("stop",))
                self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout)
        finally:
            for q in (self._inbox, self._outbox):
                q.cancel_join_thread()
                q.close()
