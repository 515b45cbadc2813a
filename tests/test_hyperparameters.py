"""The hyperparameter schedule: synchronous rounds every N transitions, one failure path (one
warning, the last good hyperparameters stay, the next round tries again)."""

from __future__ import annotations

import warnings

import pytest
import torch

from torchgpvi.config import TrainingConfig
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import InputValidationError, TorchGPVIWarning
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout


def run(agent, steps, seed=0):
    rollout(PaperPendulum(), agent.act, learner=agent, max_steps=steps, seed=seed)


def boom(model, steps, lr):
    raise RuntimeError("injected trainer fault")


def test_synchronous_rounds_run_every_n_steps():
    agent = pendulum_agent(0, background=False, value_points=20, train_every=4)
    sizes = []
    for t in range(9):
        run(agent, 1, seed=t)
        if agent.num_steps % 4 == 0:
            sizes.append(len(agent.dynamics))
    # rounds at steps 4 and 8; GP^d gets one only once it has min_points = 5 points
    assert len(agent.trainers["value"].history) == agent.value.n_trained == 2
    expected = sum(n >= agent.config.training.min_points for n in sizes)
    assert len(agent.trainers["dynamics"].history) == agent.dynamics.n_trained == expected


def test_a_failed_synchronous_round_warns_once_and_keeps_the_last_good_set():
    agent = pendulum_agent(0, background=False, value_points=20, train_every=5)
    run(agent, 5)
    good = agent.value.hyperparameters().lengthscale.clone()
    agent.trainers["value"].fit_fn = boom
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run(agent, 5, seed=1)
    msgs = [str(w.message) for w in caught if issubclass(w.category, TorchGPVIWarning)]
    assert len(msgs) == 1 and "value hyperparameter training failed" in msgs[0]
    assert len(agent.trainer_errors) == 1
    assert torch.equal(agent.value.hyperparameters().lengthscale, good)


def test_a_sliced_schedule_round_is_train_round_and_reports_a_failure_once():
    a = pendulum_agent(0, background=False, value_points=20, train_every=1000)
    b = pendulum_agent(0, background=False, value_points=20, train_every=1000)
    run(a, 12)
    run(b, 12)
    a.hyper.train_round()
    slices = sum(1 for _ in b.hyper.round_iter(10))
    assert slices == 2 * (b.config.training.steps // 10 - 1)  # GP^d, then GP^v
    for name in ("dynamics", "value"):
        ha, hb = getattr(a, name).hyperparameters(), getattr(b, name).hyperparameters()
        assert torch.equal(ha.lengthscale, hb.lengthscale) and torch.equal(ha.noise, hb.noise)
    b.trainers["value"].fit_fn = boom
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        list(b.hyper.round_iter(10))
    msgs = [str(w.message) for w in caught if issubclass(w.category, TorchGPVIWarning)]
    assert len(msgs) == 1 and "value hyperparameter training failed" in msgs[0]
    assert b.dynamics.n_trained == 2 and b.value.n_trained == 1  # GP^d's round still ran


def test_value_hyperparameters_stay_fixed_after_value_until():
    """GP^v takes part in the rounds due at 4 and 8 transitions only; GP^d in every round; the
    values keep being backed up on the fixed hyperparameters."""
    agent = pendulum_agent(0, background=False, value_points=20, train_every=4, value_train_until=8)
    ref = pendulum_agent(0, background=False, value_points=20, train_every=4)
    run(agent, 8)
    run(ref, 8)
    fixed = agent.value.hyperparameters()
    assert agent.value.n_trained == 2
    run(agent, 12, seed=1)
    run(ref, 12, seed=1)
    assert agent.value.n_trained == 2 and ref.value.n_trained == 5
    assert agent.dynamics.n_trained == ref.dynamics.n_trained >= 3
    h = agent.value.hyperparameters()
    for field in ("lengthscale", "outputscale", "noise"):
        assert torch.equal(getattr(h, field), getattr(fixed, field))
    assert not torch.equal(ref.value.hyperparameters().lengthscale, fixed.lengthscale)
    assert agent.num_sweeps == ref.num_sweeps == 20
    # a round asked for by hand trains both, as before
    agent.train_hyperparameters()
    assert agent.value.n_trained == 3


@pytest.mark.parametrize("bad", [-1, 1.5, "300", True])
def test_a_bad_value_until_is_refused_by_name(bad):
    with pytest.raises(InputValidationError, match="value_train_until"):
        pendulum_agent(0, background=False, value_train_until=bad)


def test_due_point_is_the_newest_multiple_of_every():
    cfg = TrainingConfig(every=10, value_until=300)
    assert [cfg.due_point(n) for n in (0, 9, 10, 303, 309, 310)] == [0, 0, 10, 300, 300, 310]
    assert cfg.trains("value", 300) and not cfg.trains("value", 310)
    assert cfg.trains("dynamics", 10**6) and TrainingConfig().trains("value", 10**6)


# ------------------------------------------------------------------ the data-growth schedule
def test_the_doubling_schedule_fires_at_doubling_sizes_then_every_every_max():
    cfg = TrainingConfig(every=10, schedule="doubling", every_max=200)
    fired = [n for n in range(1, 1001) if cfg.due(n)]
    assert fired == [10, 20, 40, 80, 160, 200, 400, 600, 800, 1000]
    for n in range(0, 1001):  # the count and the newest due point agree with the firings
        assert cfg.rounds_until(n) == sum(f <= n for f in fired)
        assert cfg.due_point(n) == max((f for f in fired if f <= n), default=0)
    # every_max <= every: one round every `every` transitions, as the old schedule
    for every_max in (10, 3):
        same = TrainingConfig(every=10, schedule="doubling", every_max=every_max)
        assert [n for n in range(1, 101) if same.due(n)] == list(range(10, 101, 10))


def test_the_dense_first_schedule_fires_every_every_then_every_every_max():
    cfg = TrainingConfig(every=10, schedule="dense_first", every_max=50)
    fired = [n for n in range(1, 301) if cfg.due(n)]
    assert fired == [10, 20, 30, 40, 50, 100, 150, 200, 250, 300]
    for n in range(0, 301):
        assert cfg.rounds_until(n) == sum(f <= n for f in fired)
        assert cfg.due_point(n) == max((f for f in fired if f <= n), default=0)


def test_the_every_schedule_is_the_old_one():
    cfg = TrainingConfig(every=10)
    assert cfg.schedule == "every" and cfg.optimizer == "adam"
    assert [n for n in range(0, 61) if cfg.due(n)] == [10, 20, 30, 40, 50, 60]
    assert [cfg.rounds_until(n) for n in (0, 9, 10, 19, 20, 2000)] == [0, 0, 1, 1, 2, 200]


def test_the_agent_runs_its_rounds_at_the_due_points_warm_started():
    """Rounds at 2, 4, 8 then 12, 16 transitions; each later round starts from the
    hyperparameters the previous one published (the trainer's warm start)."""
    agent = pendulum_agent(
        0,
        background=False,
        value_points=20,
        train_every=2,
        train_schedule="doubling",
        train_every_max=4,
    )
    assert agent.hyper.due(8) and not agent.hyper.due(6) and agent.hyper.rounds_until(16) == 5
    starts: list[torch.Tensor] = []
    published: list[torch.Tensor] = []
    tr = agent.trainers["value"]

    def recording_fit(gp, steps, lr):
        starts.append(gp.hyperparameters().lengthscale.clone())
        published.append(agent.value.hyperparameters().lengthscale.clone())
        return gp.fit(steps=steps, lr=lr)

    tr.fit_fn = recording_fit
    at = []
    for t in range(16):
        run(agent, 1, seed=t)
        if len(tr.history) > len(at):
            at.append(agent.num_steps)
    assert at == [2, 4, 8, 12, 16]
    assert agent.value.n_trained == 5
    for s, p in zip(starts[1:], published[1:]):  # lengthscales are not standardised
        assert torch.allclose(s, p)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"train_schedule": "sometimes"}, "train_schedule"),
        ({"train_every_max": 0}, "train_every_max"),
        ({"train_every_max": 2.5}, "train_every_max"),
        ({"hyper_optimizer": "sgd"}, "hyper_optimizer"),
    ],
)
def test_a_bad_schedule_setting_is_refused_by_name(kw, name):
    with pytest.raises(InputValidationError, match=name):
        pendulum_agent(0, background=False, **kw)


def test_lbfgs_rounds_run_through_the_schedule():
    agent = pendulum_agent(
        0, background=False, value_points=20, train_every=6, hyper_optimizer="lbfgs"
    )
    run(agent, 12)
    assert agent.trainers["value"].optimizer == "lbfgs"
    assert agent.value.n_trained == 2 and not agent.trainer_errors
