"""Control on the wall clock: every tick gets an action, a missed deadline is counted.

:func:`run_realtime` steps an environment at ``hz`` ticks per second through the one episode loop
(:func:`~torchgpvi.rollout.rollout`): at tick ``k`` (wall time ``t_0 + k / hz``) the policy acts on
the latest state, the environment steps, the learner records the transition, the agent adopts what
its learner published (in the tick's slack, off the act-to-actuation path), and the loop sleeps
until the next tick. A tick whose act + step + observe + adoption ends after the next tick's time
is a *missed deadline*; the loop then starts the next tick at once (it does not try to catch up by
skipping ticks, so the episode keeps its number of steps).

The loop runs the agent with the process learner (the wall clock's pacing; an agent built with
``background=False`` is switched by ``agent.start_learning()``, unless ``start_learner=False``):
``act`` answers from the latest published models and ``observe`` only sends the transition, so
both stay short while the learner uses the rest of each period, and when it falls behind it
skips sweeps and rounds, never data. :class:`RealtimeEpisode` records what that looked like:
act, observe and adoption latencies, missed deadlines, sweeps the learner ran per step and the
age of the values each action came from.

The loop runs torch with ``threads`` intra-op threads (default 1, restored afterwards): the
learner process has the other cores, and a second control thread waiting on a busy core made
every ``act`` ten times slower on a 2-core CPU (``docs/performance.md``). A core that sleeps
through most of a 100 ms period comes back with cold caches (on this project's CPU an ``act``
that takes 1 ms back to back took 5-6 ms after a 90 ms sleep), so by default the loop runs one
discarded greedy ``act`` on the previous state ``warmup`` seconds before each tick and
busy-waits the last ``spin`` seconds; ``warmup=None, spin=0`` sleeps plainly.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from torchgpvi._validation import check_int, check_nonnegative, check_positive
from torchgpvi.learning.base import at_threads
from torchgpvi.rollout import ObsToState, Step, Trajectory, rollout

__all__ = ["RealtimeEpisode", "run_realtime"]

_POLL_S = 0.001
"""How often :func:`run_realtime` asks whether the learner has caught up (seconds)."""


@dataclass(frozen=True)
class RealtimeEpisode:
    """One episode on the wall clock.

    Attributes:
        trajectory: the :class:`~torchgpvi.rollout.Trajectory` (``step_ms`` is act + step +
            observe).
        hz: the tick rate.
        act_ms, observe_ms: ``T`` latencies of ``act`` and ``observe`` (ms).
        adopt_ms: ``T`` time spent adopting the learner's publications in each tick's slack
            (ms; 0 in the deterministic mode).
        late_ms: ``T`` how far each tick's work ran past the next tick (ms; 0 when in time).
        value_age_ms: ``T`` age of the values each action came from (ms; ``nan`` in the
            deterministic mode, where they are always current).
        steps_behind: ``T`` transitions the learner had not yet learned from at each action.
        sweeps: sweeps the learner ran during the episode (``nan`` in the deterministic mode).
    """

    trajectory: Trajectory
    hz: float
    act_ms: np.ndarray
    observe_ms: np.ndarray
    adopt_ms: np.ndarray
    late_ms: np.ndarray
    value_age_ms: np.ndarray
    steps_behind: np.ndarray
    sweeps: float

    @property
    def missed_deadlines(self) -> int:
        """Ticks whose work ran past the next tick."""
        return int((self.late_ms > 0).sum())

    @property
    def sweeps_per_step(self) -> float:
        """Learner sweeps per control step."""
        return self.sweeps / max(len(self.trajectory), 1)

    def summary(self) -> dict[str, float]:
        """The figures a results file and TensorBoard get (ms, counts)."""

        def pct(x: np.ndarray, q: float) -> float:
            x = x[np.isfinite(x)]
            return float(np.percentile(x, q)) if x.size else math.nan

        return {
            "hz": self.hz,
            "steps": len(self.trajectory),
            "act_ms_p50": pct(self.act_ms, 50),
            "act_ms_p99": pct(self.act_ms, 99),
            "act_ms_max": pct(self.act_ms, 100),
            "observe_ms_p50": pct(self.observe_ms, 50),
            "observe_ms_p99": pct(self.observe_ms, 99),
            "observe_ms_max": pct(self.observe_ms, 100),
            "adopt_ms_p50": pct(self.adopt_ms, 50),
            "adopt_ms_p99": pct(self.adopt_ms, 99),
            "adopt_ms_max": pct(self.adopt_ms, 100),
            "missed_deadlines": self.missed_deadlines,
            "sweeps_per_step": self.sweeps_per_step,
            "value_age_ms_p50": pct(self.value_age_ms, 50),
            "value_age_ms_p99": pct(self.value_age_ms, 99),
            "steps_behind_max": float(np.max(self.steps_behind)) if len(self.steps_behind) else 0,
        }


def run_realtime(
    env: gym.Env,
    agent: Any,
    hz: float,
    *,
    max_steps: int | None = None,
    seed: int | None = None,
    options: Mapping[str, Any] | None = None,
    explore: bool = True,
    learn: bool = True,
    obs_to_state: ObsToState | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
    on_step: Callable[[Step], None] | None = None,
    threads: int | None = 1,
    warmup: float | None = 0.005,
    spin: float = 0.005,
    keep_warm: bool = False,
    adopt_lead: float | None = 0.025,
    start_learner: bool = True,
) -> RealtimeEpisode:
    """One episode of ``agent`` in ``env`` at ``hz`` ticks per second of wall time.

    Args:
        env: a Gymnasium environment (reset here with ``seed`` and ``options``).
        agent: an :class:`~torchgpvi.OnlineValueIteration` (or anything with ``act(state,
            explore)`` and ``observe(s, a, s1)``).
        hz: ticks per second (> 0), e.g. the pendulum's 10.
        max_steps: at most this many ticks (``None``: until the episode ends).
        seed, options, obs_to_state: as for :func:`~torchgpvi.rollout.rollout`.
        explore: epsilon-greedy actions (else greedy).
        learn: pass every transition to ``agent.observe``.
        clock, sleep: the wall clock (seconds) and how to wait (tests pass fakes).
        on_step: called with each :class:`~torchgpvi.rollout.Step`.
        threads: torch intra-op threads during the episode (``None``: leave as set).
        warmup: seconds before each tick at which the loop runs ``act`` once on the previous
            tick's state and discards the result, so that the tick's own ``act`` finds the
            code and the models in the caches (``None``: no warm-up). Greedy, so it draws
            nothing from the agent's exploration generator.
        spin: the last seconds before each tick are busy-waited instead of slept (0: sleep
            only); a core that sleeps comes back slow (``docs/performance.md``). Fake clocks
            need 0.
        keep_warm: repeat the warm-up act through the ``warmup`` window: discarded greedy acts
            one after another while the next (timed by the last) still ends 20 % before the
            tick, then the ``spin``. One warm-up after a sleep does not bring ``act`` back to
            its back-to-back speed (``benchmarks/act_gap.py``); several do, at the cost of the
            window's CPU time on the control core.
        adopt_lead: background agents: seconds before each tick by which the loop adopts the
            learner's newest models. Until then it waits (sleeping in 1 ms polls of
            ``agent.learner_caught_up()``) for the models that include the transition just
            observed, so that the action comes from them (the deterministic mode's
            information); if they are not published by then, it adopts what is. ``None``:
            adopt right after ``observe``, whatever has been published (at best the models
            without the transition just observed, which the next action then lacks).
            Adoption that runs past the tick counts as a missed deadline.
        start_learner: an agent that learns in process (``background=False``) gets the
            process learner first (``agent.start_learning()``, the wall clock's pacing: ``act``
            and ``observe`` never wait for learning); it stays for later episodes, until
            ``agent.stop_learning()``. ``False`` runs the agent as it is: every ``observe``
            then learns inline, and a tick that takes longer than the period is counted as a
            missed deadline.

    Returns:
        The :class:`RealtimeEpisode`.

    Raises:
        InputValidationError: naming ``hz``, ``threads``, ``warmup`` or ``spin``.
    """
    period = 1.0 / check_positive(hz, "hz")
    _check_timing(threads, warmup, spin, adopt_lead)
    background = _learner_for(agent, learn, start_learner)
    loop = _TickLoop(
        agent,
        period,
        background=background,
        lead=adopt_lead if background else None,
        explore=explore,
        learn=learn,
        clock=clock,
        sleep=sleep,
        warmup=warmup,
        spin=spin,
        keep_warm=keep_warm,
    )
    with at_threads(threads) if threads is not None else contextlib.nullcontext():
        traj = rollout(
            env,
            loop.act,
            learner=loop,
            max_steps=max_steps,
            seed=seed,
            options=options,
            obs_to_state=obs_to_state,
            on_step=on_step,
        )
    sweeps = loop.finish()
    return loop.episode(traj, float(hz), sweeps)


def _check_timing(
    threads: int | None, warmup: float | None, spin: float, adopt_lead: float | None
) -> None:
    """Validate :func:`run_realtime`'s timing options (``InputValidationError`` naming one)."""
    if threads is not None:
        check_int(threads, "threads", minimum=1)
    if warmup is not None:
        check_nonnegative(warmup, "warmup")
    check_nonnegative(spin, "spin")
    if adopt_lead is not None:
        check_nonnegative(adopt_lead, "adopt_lead")


def _learner_for(agent: Any, learn: bool, start_learner: bool) -> bool:
    """Whether ``agent`` learns in the background during the episode; an in-process learner
    is switched to the process learner first when ``learn and start_learner``."""
    background = bool(getattr(getattr(agent, "learner", None), "background", False))
    if learn and start_learner and not background and hasattr(agent, "start_learning"):
        agent.start_learning()
        background = True
    return background


class _TickLoop:
    """One episode's ticks: the policy (:meth:`act`) and the learner (:meth:`observe`) that
    :func:`~torchgpvi.rollout.rollout` calls, and the per-tick figures they record.

    ``tick`` is the wall time of the current tick (``None`` before the first); each list gets
    one entry per tick. Nothing is allocated per tick beyond those entries.
    """

    def __init__(
        self,
        agent: Any,
        period: float,
        *,
        background: bool,
        lead: float | None,
        explore: bool,
        learn: bool,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        warmup: float | None,
        spin: float,
        keep_warm: bool,
    ) -> None:
        self.agent, self.period, self.background, self.lead = agent, period, background, lead
        self.explore, self.learn, self.clock, self.sleep = explore, learn, clock, sleep
        self.warmup, self.spin, self.keep_warm = warmup, spin, keep_warm
        self.stats = getattr(agent, "learner_stats", None)
        self.sweeps0 = self.stats.sweeps if background and self.stats is not None else 0
        self.caught_up = getattr(agent, "learner_caught_up", None)
        self.tick: float | None = None
        self.last: np.ndarray | None = None  # the previous tick's state (the warm-up's)
        self.act_ms: list[float] = []
        self.observe_ms: list[float] = []
        self.adopt_ms: list[float] = []
        self.late_ms: list[float] = []
        self.ages: list[float] = []
        self.behind: list[int] = []

    def wait_until(self, t: float) -> None:
        """Sleep until ``spin`` before ``t``, then busy-wait."""
        clock, spin = self.clock, self.spin
        rest = t - clock()
        if rest <= 0:
            return
        if rest > spin:
            self.sleep(rest - spin)
        if spin > 0:
            while clock() < t:
                pass

    def adopt_before(self, tick: float, lead: float) -> float:
        """Adopt the newest models by ``tick - lead`` (waiting for the latest transition's
        until then); the tick, moved to now if the adoption ran past it."""
        clock, deadline = self.clock, tick - lead
        if self.caught_up is not None:
            while clock() < deadline and not self.caught_up():
                self.sleep(min(_POLL_S, max(deadline - clock(), 0.0)))
        t0 = clock()
        self.agent.adopt_published()
        now = clock()
        self.adopt_ms[-1] += 1e3 * (now - t0)
        if now > tick:  # the adoption ran past this tick: the previous tick's work was late
            self.late_ms[-1] = max(self.late_ms[-1], 1e3 * (now - tick))
            tick = now
        return tick

    def warm_up(self, tick: float, warmup: float) -> None:
        """At ``warmup`` before ``tick``, one discarded greedy ``act`` on the previous state
        (with ``keep_warm``, more while the next still ends 20 % before the tick)."""
        clock, act, start = self.clock, self.agent.act, tick - warmup
        self.wait_until(start)
        act(self.last, explore=False)  # warms the caches; discarded
        if self.keep_warm:
            t0 = clock()
            took = t0 - start  # the first warm-up's duration, about
            while tick - t0 > 1.2 * took:
                act(self.last, explore=False)
                t1 = clock()
                t0, took = t1, t1 - t0

    def act(self, s: np.ndarray) -> np.ndarray:
        """The policy: adopt, warm up and wait for this tick's time, then ``agent.act``."""
        tick, clock = self.tick, self.clock
        if tick is not None and self.lead is not None:
            tick = self.adopt_before(tick, self.lead)
        if tick is not None:  # wait for this tick's time (the first tick starts now)
            warmup = self.warmup
            if warmup is not None and self.last is not None and tick - clock() > warmup:
                self.warm_up(tick, warmup)
            self.wait_until(tick)
        else:
            tick = clock()
        self.tick = tick
        t0 = clock()
        a = self.agent.act(s, explore=self.explore)
        self.act_ms.append(1e3 * (clock() - t0))
        self.last = s
        if self.background:
            self.ages.append(1e3 * self.stats.age_s())
            self.behind.append(self.agent.num_steps - self.stats.transitions)
        else:
            self.ages.append(math.nan)
            self.behind.append(0)
        return a

    @property
    def learns_reward(self) -> bool:
        """The agent's: ``rollout`` then passes each step's reward on (a learned reward)."""
        return bool(getattr(self.agent, "learns_reward", False))

    def observe(self, s: np.ndarray, a: np.ndarray, s1: np.ndarray, **kw: Any) -> Any:
        """The learner: ``agent.observe`` (just sending it, in the background), the adoption
        without a lead, and the tick's lateness; moves ``tick`` to the next one."""
        agent, clock = self.agent, self.clock
        t0 = clock()
        if not self.learn:
            out = None
        elif self.background:
            out = agent.observe(s, a, s1, adopt=False, **kw)
        else:
            out = agent.observe(s, a, s1, **kw)
        t1 = clock()
        if self.background and self.lead is None:  # the slack: adopt the newest models now
            agent.adopt_published()
        now = clock()
        self.observe_ms.append(1e3 * (t1 - t0))
        self.adopt_ms.append(1e3 * (now - t1))
        nxt = self.tick + self.period  # type: ignore[operator]
        self.late_ms.append(max(0.0, 1e3 * (now - nxt)))
        self.tick = max(nxt, now) if now > nxt else nxt
        return out

    def finish(self) -> float:
        """After the last tick: adopt what was published; the learner's sweeps of the episode
        (``nan`` without a background learner)."""
        if not self.background:
            return math.nan
        t0 = self.clock()
        self.agent.adopt_published()
        if self.lead is not None and self.adopt_ms:  # the last tick's adoption (no tick follows)
            self.adopt_ms[-1] += 1e3 * (self.clock() - t0)
        return float(self.agent.learner_stats.sweeps - self.sweeps0)

    def episode(self, traj: Trajectory, hz: float, sweeps: float) -> RealtimeEpisode:
        """The :class:`RealtimeEpisode` of ``traj`` with what the ticks recorded."""
        return RealtimeEpisode(
            trajectory=traj,
            hz=hz,
            act_ms=np.asarray(self.act_ms),
            observe_ms=np.asarray(self.observe_ms),
            adopt_ms=np.asarray(self.adopt_ms),
            late_ms=np.asarray(self.late_ms),
            value_age_ms=np.asarray(self.ages),
            steps_behind=np.asarray(self.behind),
            sweeps=sweeps,
        )
