"""The hyperparameter schedule: synchronous rounds every N steps, background threads, one
failure path (one warning; a failed trainer stays stopped until restart_training)."""

from __future__ import annotations

import time
import warnings

import numpy as np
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
    agent = pendulum_agent(0, value_points=20, train_every=4)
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
    agent = pendulum_agent(0, value_points=20, train_every=5)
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


def test_background_fault_is_reported_once_stays_stopped_until_restart():
    agent = pendulum_agent(6, value_points=20, background=True)
    try:
        run(agent, 10, seed=6)
        # stop first: a round that finished as the thread stopped is applied by stop_training,
        # so what is in use now is the last good set the fault must not disturb
        agent.stop_training()
        good = agent.value.hyperparameters().lengthscale.clone()
        for tr in agent.trainers.values():
            tr.fit_fn = boom
        agent.start_training()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            deadline = time.time() + 20
            while len(agent.trainer_errors) < 2 and time.time() < deadline:
                run(agent, 2, seed=7)
                time.sleep(0.05)
            assert len(agent.trainer_errors) == 2, "the faults never reached the agent"
            # ten more steps: no trainer restarts silently, no error is reported again
            run(agent, 10, seed=8)
        msgs = [w for w in caught if issubclass(w.category, TorchGPVIWarning)]
        assert len(msgs) == 2  # one per failed trainer, one path
        assert len(agent.trainer_errors) == 2
        assert all(tr.failed and not tr.running for tr in agent.trainers.values())
        assert torch.equal(agent.value.hyperparameters().lengthscale, good)
        a = agent.act(np.array([0.1, 0.0]), explore=False)  # still controlling
        assert a.shape == (1,) and np.isfinite(a).all()
        for tr in agent.trainers.values():
            tr.fit_fn = lambda m, s, lr: m.fit(steps=s, lr=lr)
        rounds = {name: len(tr.history) for name, tr in agent.trainers.items()}
        agent.restart_training()
        assert not any(tr.failed for tr in agent.trainers.values())
        deadline = time.time() + 30
        while time.time() < deadline and all(
            len(tr.history) == rounds[name] for name, tr in agent.trainers.items()
        ):
            run(agent, 2, seed=9)
    finally:
        agent.close()
    # the restarted trainers complete new rounds
    assert any(len(tr.history) > rounds[name] for name, tr in agent.trainers.items())
    assert not agent.hyper.running


def test_stop_training_applies_a_result_offered_as_the_thread_ended():
    agent = pendulum_agent(6, value_points=20, background=False)
    try:
        run(agent, 10, seed=6)
        gp = agent.value.gp
        trained = gp.spawn(gp.inputs[:0], gp.targets[:0])
        trained.set_hyperparameters(lengthscale=torch.tensor([[0.7, 2.5]], dtype=torch.float64))
        agent.value.offer_hyperparameters(trained.state_dict())  # as a round ending does
        agent.stop_training()
        # in use now, not at some later call
        torch.testing.assert_close(
            agent.value.gp.hyperparameters().lengthscale,
            torch.tensor([[0.7, 2.5]], dtype=torch.float64),
        )
    finally:
        agent.close()
