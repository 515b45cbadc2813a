"""The hyperparameter schedule: synchronous rounds every N transitions, one failure path (one
warning, the last good hyperparameters stay, the next round tries again)."""

from __future__ import annotations

import warnings

import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import TorchGPVIWarning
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
