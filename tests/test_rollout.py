"""The one episode loop: states T+1 x d, the learner sees every transition, hooks and clocks."""

from __future__ import annotations

import numpy as np
import pytest

from torchgpvi.envs import Blimp, PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.rollout import Step, Trajectory, greedy, rollout


class Recorder:
    def __init__(self) -> None:
        self.seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def observe(self, s: np.ndarray, a: np.ndarray, s1: np.ndarray) -> int:
        self.seen.append((s, a, s1))
        return len(self.seen)


def test_stops_at_truncation_and_uses_the_reset_options() -> None:
    env = PaperPendulum(noise_std=0.0, max_steps=10)
    run = rollout(env, lambda s: np.array([1.0]), max_steps=100, options={"state": [0.5, 0.0]})
    assert isinstance(run, Trajectory) and len(run) == 10 and run.truncated
    assert run.states.shape == (11, 2) and run.actions.shape == (10, 1)
    assert run.rewards.shape == run.step_ms.shape == (10,) and len(run.infos) == 11
    np.testing.assert_array_equal(run.states[0], [0.5, 0.0])
    assert run.learned == ()
    with pytest.raises(ValueError):
        run.states[0, 0] = 1.0  # read-only


def test_the_learner_sees_every_transition_in_order() -> None:
    learner = Recorder()
    run = rollout(PaperPendulum(), lambda s: np.array([0.5]), learner=learner, seed=3)
    assert len(learner.seen) == len(run) == 50
    for t, (s, a, s1) in enumerate(learner.seen):
        np.testing.assert_array_equal(s, run.states[t])
        np.testing.assert_array_equal(a, run.actions[t])
        np.testing.assert_array_equal(s1, run.states[t + 1])
    assert run.learned == tuple(range(1, 51))
    assert run.episode_return == pytest.approx(float(np.sum(run.rewards)))


def test_seeded_noise_repeats() -> None:
    a = rollout(PaperPendulum(), lambda s: np.array([1.0]), max_steps=20, seed=4)
    b = rollout(PaperPendulum(), lambda s: np.array([1.0]), max_steps=20, seed=4)
    np.testing.assert_array_equal(a.states, b.states)


def test_continuous_runs_past_truncation_and_the_hook_sees_each_step() -> None:
    steps: list[Step] = []
    ticks = iter(range(1000))
    run = rollout(
        Blimp(max_steps=5),
        lambda s: np.array([0.1]),
        max_steps=12,
        seed=0,
        options={"h": 1.0},
        continuous=True,
        timer=lambda: float(next(ticks)),
        on_step=steps.append,
    )
    assert len(run) == 12 and [st.t for st in steps] == list(range(12))
    np.testing.assert_array_equal(run.step_ms, np.full(12, 1e3))  # one tick per step
    assert steps[0].info is run.infos[0] and steps[0].next_info is run.infos[1]
    np.testing.assert_array_equal(steps[3].next_state, run.states[4])
    with pytest.raises(InputValidationError, match="max_steps"):
        rollout(Blimp(), lambda s: np.zeros(1), continuous=True)


def test_policy_reset_and_greedy() -> None:
    class Counting:
        def __init__(self) -> None:
            self.resets = 0

        def reset(self) -> None:
            self.resets += 1

        def __call__(self, s: np.ndarray) -> np.ndarray:
            return np.zeros(1)

        def act(self, s: np.ndarray, explore: bool = True) -> np.ndarray:
            return np.array([0.0 if explore else 2.0])

    p = Counting()
    rollout(PaperPendulum(), p, max_steps=3)
    rollout(PaperPendulum(), p, max_steps=3)
    assert p.resets == 2
    run = rollout(PaperPendulum(), greedy(p), max_steps=2)
    np.testing.assert_array_equal(run.actions, [[2.0], [2.0]])
