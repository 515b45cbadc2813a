"""The learner process: Algorithm 1's learning in another process, and what it publishes.

:class:`~torchgpvi.learning.ProcessLearner` starts :func:`learner_main` in a spawned process
with a deterministic copy of the agent (the in-process learner's code: add or project, GP^v
additions, sweeps, hyperparameter rounds). The process takes the queued transitions as a batch
(every one is learned; one set of sweeps for the batch, so it keeps up however long a round
took), runs the rounds in slices of ``learner.round_slice`` Adam steps with the transitions
that arrive meanwhile in between, and in the remaining time runs further sweeps (at most
``learner.max_sweeps`` between two batches). After each batch it *publishes* the models ``act``
needs, both GPs' support data, hyperparameters and Cholesky factors, which the control process
adopts without factorising anything (:meth:`~torchgpvi.gp.GaussianProcess.adopt`).

A watchdog thread in the process beats a shared heartbeat every 0.2 s and ends the process
when its owner is gone (re-parented: the owner was killed), so a learner never outlives the
program that started it. The process ignores SIGINT: Ctrl-C is the owner's to handle.
"""

from __future__ import annotations

import os
import queue
import signal
import threading
import time
import traceback
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchgpvi.gp.factor import Factor
from torchgpvi.learning.channel import Sender

__all__ = ["GPState", "Publication", "adopt", "learner_main", "merge", "publication"]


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
        transitions: transitions the published models have learned from (the agent's
            ``num_steps`` count: absolute, not since the learner started).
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
    with torch.no_grad():
        f = ogp.factor()
    factor = {name: _np(getattr(f, name)) for name in _FACTOR_TENSORS}
    factor.update({name: getattr(f, name) for name in _FACTOR_PLAIN})
    return GPState(
        inputs=_np(ogp.inputs),
        targets=_np(ogp.targets),
        hyperparameters={k: _np(v) for k, v in ogp.hyperparameter_state().items()},
        factor=factor,
        counters=(ogp.n_added, ogp.n_projected, ogp.n_evicted, ogp.n_trained),
        version=_version(ogp),
    )


def _version(ogp: Any) -> tuple[int, int]:
    return (ogp.data_version, ogp.n_trained)


def adopt(ogp: Any, state: GPState) -> None:
    """Make the control process's copy ``ogp`` (an ``OnlineGP``) hold a published GP (its
    hyperparameters are loaded only when they changed)."""
    kw = {"dtype": ogp.dtype, "device": ogp.device}
    hyper = None
    if state.counters[3] != ogp.n_trained:
        hyper = {
            k: torch.from_numpy(v).to(device=ogp.device) for k, v in state.hyperparameters.items()
        }
    inputs = torch.from_numpy(state.inputs).to(**kw)
    fields = {name: torch.from_numpy(state.factor[name]).to(**kw) for name in _FACTOR_TENSORS}
    fields.update({name: state.factor[name] for name in _FACTOR_PLAIN})
    k = fields["L"].shape[0]
    factor = Factor(X=inputs.unsqueeze(0).expand(k, *inputs.shape), **fields)
    targets = torch.from_numpy(state.targets).to(**kw)
    ogp.adopt(inputs, targets, factor, hyperparameters=hyper, counters=state.counters)


def publication(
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
_BEAT_S = 0.2  # the watchdog's period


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


def _owner_alive(owner: int) -> bool:
    try:
        os.kill(owner, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a process of another user took the pid: the owner is gone
        return False
    return True


def _watchdog(beat: Any, owner: int) -> None:
    """Beat the heartbeat; end the process as soon as its owner is gone.

    The process's parent is the owner (``spawn``) or the fork server the owner started
    (``forkserver``), which exits when the owner does: either way the process is re-parented
    when its owner dies. The owner's pid is also checked directly.
    """
    parent = os.getppid()
    while True:
        if os.getppid() != parent or not _owner_alive(owner):
            os._exit(0)
        beat.value = time.monotonic()
        time.sleep(_BEAT_S)


class _Rounds:
    """The hyperparameter round in progress, run in slices between batches of transitions."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.slice = agent.config.learner.round_slice or agent.config.training.steps
        self.started = agent.hyper.rounds_until(agent.num_steps)  # rounds due and started
        self.gen: Any = None

    @property
    def due(self) -> bool:
        """Whether a round fell due since the last one started."""
        return self.agent.hyper.rounds_until(self.agent.num_steps) > self.started

    def start(self) -> None:
        n = self.agent.num_steps
        self.started = self.agent.hyper.rounds_until(n)
        self.gen = self.agent.hyper.round_iter(self.slice, self.agent.config.training.due_point(n))

    def advance(self, to_end: bool) -> bool:
        """One slice of the round in progress (or all of it); True when it ended."""
        try:
            while True:
                next(self.gen)
                if not to_end:
                    return False
        except StopIteration:
            self.gen = None
            return True

    def finish_due(self) -> bool:
        """The round in progress and a due one, to their ends (a flush); True if any ended."""
        ended = False
        if self.gen is not None:
            ended = self.advance(to_end=True)
        if self.due:
            self.start()
            ended = self.advance(to_end=True) or ended
        return ended


def learner_main(payload: dict[str, Any], inbox: Any, conn: Any, beat: Any, owner: int) -> None:
    """The learner process: rebuild the agent from ``payload`` (``payload["agent_class"]``,
    in-process learning), then learn from the transitions in ``inbox`` and publish through
    ``conn`` (the writing end of the owner's :func:`.channel.pipe`) until told to stop.

    Its work, by priority: (1) the queued transitions, all of them at once (each added or
    projected, then one set of ``config.sweeps`` sweeps for the batch), published at once;
    (2) the hyperparameter round due, in slices of ``learner.round_slice`` Adam steps, so that
    transitions arriving meanwhile wait at most one slice (rounds that fall due while one runs
    are merged into the next); (3) extra sweeps, at most ``learner.max_sweeps`` between two
    batches. A flush finishes the round in progress and a due one before it answers, so models
    waited for have had the rounds the in-process learner would have run.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the owner's
    threading.Thread(target=_watchdog, args=(beat, owner), daemon=True).start()
    outbox = Sender(conn)
    try:
        torch.set_num_threads(payload.pop("threads"))
        warnings.simplefilter("ignore")  # reported through the publications instead
        cls = payload.pop("agent_class")
        agent = cls.from_payload(payload)
        _serve(agent, inbox, outbox)
    except BaseException as exc:  # reported, never swallowed
        outbox.put(("error", None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        outbox.close(timeout=30.0)  # the message is in the pipe before the process ends
        return
    os._exit(0)  # told to stop: no interpreter teardown (the owner drains nothing more)


def _serve(agent: Any, inbox: Any, outbox: Any) -> None:
    lc = agent.config.learner
    max_sweeps = lc.max_sweeps
    sweeps0 = agent.num_sweeps
    extra = reported = 0
    rounds = _Rounds(agent)
    sweep_ms, last_pub = float("nan"), 0.0
    published: dict[str, tuple[int, int]] = {}
    outbox.put(("ready", None, None))
    while True:
        sweepable = len(agent.value) > 0 and (max_sweeps is None or extra < max_sweeps)
        idle = rounds.gen is None and not rounds.due and not sweepable
        items = _drain(inbox, block=idle)
        if any(item[0] == "stop" for item in items):
            return
        moved = [item[1:] for item in items if item[0] == "transition"]
        flushes = [item[1] for item in items if item[0] == "flush"]
        ended = False
        if moved:  # (1) every queued transition, one set of sweeps for the batch
            last = len(moved) - 1
            for i, (s, a, s1, constrained) in enumerate(moved):
                agent.learn_transition(
                    *agent.check_transition(s, a, s1),
                    sweeps=agent.config.sweeps if i == last else 0,
                    train=False,
                    constrained=constrained,
                )
            extra = 0
        elif rounds.gen is not None:  # (2) a slice of the round in progress
            ended = rounds.advance(to_end=False)
        elif rounds.due:
            rounds.start()
            ended = rounds.advance(to_end=False)
        elif sweepable:  # (3) free time: one more sweep towards the current values
            t0 = time.perf_counter()
            agent.sweep(repeated=max_sweeps is None or max_sweeps > 1)
            sweep_ms = 1e3 * (time.perf_counter() - t0)
            extra += 1
        if flushes:
            ended = rounds.finish_due() or ended
        errs = [str(e) for e in agent.trainer_errors[reported:]]
        reported = len(agent.trainer_errors)
        now = time.monotonic()
        extra_due = extra and now - last_pub >= _PUBLISH_EVERY_S
        if flushes or moved or ended or errs or extra_due:
            agent.guard.flush(agent.logger)  # free-time sweeps' divergences, counted
            sweeps = agent.num_sweeps - sweeps0
            pub = publication(agent, agent.num_steps, sweeps, errs, sweep_ms, published)
            if flushes:
                outbox.put(("flushed", flushes[-1], pub))
            else:
                outbox.put(("published", None, pub))
            last_pub = now
