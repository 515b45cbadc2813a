"""Slow experiment tests (``pytest -m slow``): the agent learns the paper's swing-up."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.evaluation import PENDULUM_OPTIMUM, pendulum_evaluator
from torchgpvi.presets import pendulum_agent
from torchgpvi.training import train


@pytest.mark.slow
def test_single_seed_reaches_1_25_x_the_optimum_within_10_episodes():
    torch.set_num_threads(1)
    agent = pendulum_agent(0, background=False)
    records = train(PaperPendulum(), agent, 10, evaluate=pendulum_evaluator, seed=0)
    best = min(r.eval_error for r in records)
    assert best <= 1.25 * PENDULUM_OPTIMUM, [round(r.eval_error, 1) for r in records]
