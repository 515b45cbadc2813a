"""Slow experiment tests (``pytest -m slow``): the agent learns the paper's swing-up."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.evaluation import evaluate_pendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.training import train

OPTIMUM = 112.353  # finite-horizon DP on the true model (benchmarks/dp_convergence.py)


@pytest.mark.slow
def test_single_seed_reaches_1_25_x_the_optimum_within_10_episodes():
    torch.set_num_threads(1)
    agent = pendulum_agent(0)

    def evaluate(ag):
        res = evaluate_pendulum(lambda s: ag.act(s, explore=False))
        return res.error, res.states

    records = train(PaperPendulum(), agent, 10, evaluate=evaluate, seed=0)
    best = min(r.eval_error for r in records)
    assert best <= 1.25 * OPTIMUM, [round(r.eval_error, 1) for r in records]
