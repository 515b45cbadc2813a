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

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from torchgpvi._validation import check_int, check_nonnegative, check_positive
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
    if threads is not None:
        check_int(threads, "threads", minimum=1)
    if warmup is not None:
        check_nonnegative(warmup, "warmup")
    check_nonnegative(spin, "spin")
    if adopt_lead is not None:
        check_nonnegative(adopt_lead, "adopt_lead")
    act_ms: list[float] = []
    observe_ms: list[float] = []
    adopt_ms: list[float] = []
    late_ms: list[float] = []
    ages: list[float] = []
    behind: list[int] = []
    background = bool(getattr(getattr(agent, "learner", None), "background", False))
    if learn and start_learner and not background and hasattr(agent, "start_learning"):
        agent.start_learning()
        background = True
    stats = getattr(agent, "learner_stats", None)
    sweeps0 = stats.sweeps if background and stats is not None else 0
    state: dict[str, Any] = {"tick": None, "last": None}

    def wait_until(t: float) -> None:
        """Sleep until ``spin`` before ``t``, then busy-wait."""
        rest = t - clock()
        if rest <= 0:
            return
        if rest > spin:
            sleep(rest - spin)
        if spin > 0:
            while clock() < t:
                pass

    caught_up = getattr(agent, "learner_caught_up", None)
    lead = adopt_lead if background else None

    def adopt_before(tick: float) -> float:
        """Adopt the newest models by ``tick - lead`` (waiting for the latest transition's
        until then); the tick, moved to now if the adoption ran past it."""
        deadline = tick - lead  # type: ignore[operator]
        if caught_up is not None:
            while clock() < deadline and not caught_up():
                sleep(min(_POLL_S, max(deadline - clock(), 0.0)))
        t0 = clock()
        agent.adopt_published()
        now = clock()
        adopt_ms[-1] += 1e3 * (now - t0)
        if now > tick:  # the adoption ran past this tick: the previous tick's work was late
            late_ms[-1] = max(late_ms[-1], 1e3 * (now - tick))
            tick = now
        return tick

    def policy(s: np.ndarray) -> np.ndarray:
        tick = state["tick"]
        if tick is not None and lead is not None:
            tick = adopt_before(tick)
        if tick is not None:  # wait for this tick's time (the first tick starts now)
            if warmup is not None and state["last"] is not None and tick - clock() > warmup:
                wait_until(tick - warmup)
                agent.act(state["last"], explore=False)  # warms the caches; discarded
                if keep_warm:
                    t0 = clock()
                    last = t0 - (tick - warmup)  # the first warm-up's duration, about
                    while tick - t0 > 1.2 * last:
                        agent.act(state["last"], explore=False)
                        t1 = clock()
                        t0, last = t1, t1 - t0
            wait_until(tick)
        else:
            tick = clock()
        state["tick"] = tick
        t0 = clock()
        a = agent.act(s, explore=explore)
        act_ms.append(1e3 * (clock() - t0))
        state["last"] = s
        if background:
            ages.append(1e3 * stats.age_s())
            behind.append(agent.num_steps - stats.transitions)
        else:
            ages.append(math.nan)
            behind.append(0)
        return a

    class _Recorder:
        def observe(self, s: np.ndarray, a: np.ndarray, s1: np.ndarray) -> Any:
            t0 = clock()
            if not learn:
                out = None
            elif background:
                out = agent.observe(s, a, s1, adopt=False)
            else:
                out = agent.observe(s, a, s1)
            t1 = clock()
            if background and lead is None:  # the slack: adopt the newest models now
                agent.adopt_published()
            now = clock()
            observe_ms.append(1e3 * (t1 - t0))
            adopt_ms.append(1e3 * (now - t1))
            nxt = state["tick"] + period
            late_ms.append(max(0.0, 1e3 * (now - nxt)))
            state["tick"] = max(nxt, now) if now > nxt else nxt
            return out

    saved_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        traj = rollout(
            env,
            policy,
            learner=_Recorder(),
            max_steps=max_steps,
            seed=seed,
            options=options,
            obs_to_state=obs_to_state,
            on_step=on_step,
        )
    finally:
        torch.set_num_threads(saved_threads)
    if background:
        t0 = clock()
        agent.adopt_published()
        if lead is not None and adopt_ms:  # the last tick's adoption (no tick follows)
            adopt_ms[-1] += 1e3 * (clock() - t0)
        sweeps = float(agent.learner_stats.sweeps - sweeps0)
    else:
        sweeps = math.nan
    return RealtimeEpisode(
        trajectory=traj,
        hz=float(hz),
        act_ms=np.asarray(act_ms),
        observe_ms=np.asarray(observe_ms),
        adopt_ms=np.asarray(adopt_ms),
        late_ms=np.asarray(late_ms),
        value_age_ms=np.asarray(ages),
        steps_behind=np.asarray(behind),
        sweeps=sweeps,
    )
