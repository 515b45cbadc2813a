"""The models' TensorBoard tags named after the env's coordinates, and episode scalars at the
environment step the episode ended."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.logging import MemoryLogger, coordinate_names, log_models, model_tags
from torchgpvi.presets import pendulum_agent
from torchgpvi.training import train


def test_model_tags_follow_the_names():
    tags = model_tags(("phi", "phi_dot"), ("torque",))
    assert tags["dynamics"]["phi_dot"] == [
        "hyper/dynamics/phi_dot/lengthscale_phi",
        "hyper/dynamics/phi_dot/lengthscale_phi_dot",
        "hyper/dynamics/phi_dot/lengthscale_torque",
        "hyper/dynamics/phi_dot/signal_var",
        "hyper/dynamics/phi_dot/noise_var",
    ]
    assert tags["value"]["value"][0] == "hyper/value/lengthscale_phi"
    assert coordinate_names(2, 1) == (("s0", "s1"), ("a0",))
    for bad in (("x",), ("x", "x"), ("x", "")):
        with pytest.raises(InputValidationError, match="state_names"):
            coordinate_names(2, 1, bad)
    with pytest.raises(InputValidationError, match="action_names"):
        coordinate_names(2, 1, ("x", "y"), ("x",))


def test_log_models_records_the_hyperparameters_under_named_tags():
    agent = pendulum_agent(0, value_points=10, background=False)
    x = torch.rand(12, 3, dtype=torch.float64)
    agent.dynamics.add(x, torch.rand(12, 2, dtype=torch.float64))
    lg = MemoryLogger()
    log_models(agent, lg, ("phi", "phi_dot"), ("torque",))
    lg.dump(7)
    h = agent.dynamics.hyperparameters()
    assert lg.last("support/dynamics") == 12 and lg.last("support/value") == 10
    assert lg.last("hyper/dynamics/phi_dot/lengthscale_torque") == pytest.approx(
        float(h.lengthscale[1, 2])
    )
    assert lg.last("hyper/dynamics/phi/noise_var") == pytest.approx(float(h.noise[0]))
    hv = agent.value.hyperparameters()
    assert lg.last("hyper/value/lengthscale_phi_dot") == pytest.approx(float(hv.lengthscale[0, 1]))
    assert "hyper/dynamics/mll" in lg.scalars and lg.steps == [7]


def test_training_logs_at_environment_steps_with_the_envs_names():
    agent = pendulum_agent(1, value_points=20, background=False, train_every=25, hyper_steps=3)
    lg = MemoryLogger()
    records = train(PaperPendulum(max_steps=20), agent, 3, logger=lg)
    assert [r.total_steps for r in records] == [20, 40, 60]
    assert [s for s, _ in lg.scalars["charts/episode_return"]] == [20, 40, 60]
    assert [v for _, v in lg.scalars["charts/episode"]] == [1, 2, 3]
    assert "hyper/dynamics/phi_dot/lengthscale_torque" in lg.scalars
    assert not any("out0" in t for t in lg.scalars)
