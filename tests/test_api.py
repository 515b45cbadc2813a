"""The top-level API: the public names import from ``torchgpvi`` itself, cheaply."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import torchgpvi

ROOT = Path(__file__).resolve().parents[1]


def test_public_names_are_the_library_objects():
    from torchgpvi import (
        ActionConfig,
        AgentConfig,
        DynamicsConfig,
        GaussianProcess,
        GuardConfig,
        OnlineGP,
        OnlineValueIteration,
        QuadraticReward,
        SaturatingReward,
        TrainingConfig,
        ValueConfig,
        agent,
        config,
        gp,
        rewards,
    )

    assert OnlineValueIteration is agent.OnlineValueIteration
    assert GaussianProcess is gp.GaussianProcess and OnlineGP is gp.OnlineGP
    assert QuadraticReward is rewards.QuadraticReward
    assert SaturatingReward is rewards.SaturatingReward
    for cls in (AgentConfig, ActionConfig, DynamicsConfig, ValueConfig, TrainingConfig):
        assert getattr(config, cls.__name__) is cls
    assert GuardConfig is config.GuardConfig
    assert set(torchgpvi.__all__) <= set(dir(torchgpvi))
    with pytest.raises(AttributeError, match="no_such_name"):
        torchgpvi.no_such_name  # noqa: B018


def test_import_torchgpvi_does_not_load_gpytorch_or_matplotlib():
    code = "import sys, torchgpvi; print('gpytorch' in sys.modules, 'matplotlib' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]


def test_jitter_escalation_replaces_the_clashing_name():
    from torchgpvi import settings
    from torchgpvi.errors import InputValidationError

    assert not hasattr(settings, "cholesky_jitter")
    with settings.jitter_escalation(initial=1e-6, scale=2.0, max_tries=3):
        assert settings.jitter_escalation.value() == (1e-6, 2.0, 3)
    assert settings.jitter_escalation.value() == (1e-10, 10.0, 8)
    for kw, name in (
        ({"initial": 0}, "initial"),
        ({"scale": 1}, "scale"),
        ({"max_tries": 0}, "max_tries"),
    ):
        with pytest.raises(InputValidationError, match=name):
            settings.jitter_escalation(**kw)
