"""AgentConfig: validated once, flat and nested spellings, plain data, presets as configs."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.config import (
    FLAT_KEYS,
    ActionConfig,
    AgentConfig,
    DynamicsConfig,
    ValueConfig,
    uniform_states,
)
from torchgpvi.errors import InputValidationError
from torchgpvi.presets import BLIMP, PENDULUM, blimp_config, pendulum_agent, pendulum_config
from torchgpvi.rewards import QuadraticReward


def base(**kw) -> AgentConfig:
    return AgentConfig.create(state_dim=2, action_low=[-5.0], action_high=[5.0], **kw)


def test_flat_and_nested_spellings_build_the_same_config():
    flat = base(nu_dynamics=0.2, n_actions=41, train_every=7, value_noise_floor=3.0, gamma=0.9)
    nested = base(
        dynamics={"nu": 0.2},
        actions=ActionConfig((-5.0,), (5.0,), grid_points=41),
        training={"every": 7},
        value=ValueConfig(noise_floor=3.0),
        gamma=0.9,
    )
    assert flat == nested
    assert flat.dynamics.nu == 0.2 and flat.actions.grid_points == 41
    assert flat.training.every == 7 and flat.value.noise_floor == 3.0


def test_every_flat_key_reaches_its_field():
    for key, (section, name) in FLAT_KEYS.items():
        cfg = base(state_low=(-1.0, -1.0), state_high=(1.0, 1.0))
        value = getattr(getattr(cfg, section), name)
        # a different valid value of the same kind
        new = {
            bool: lambda v: not v,
            int: lambda v: v + 1,
            float: lambda v: v * 0.5 + 0.25,
            str: lambda v: {
                "grid": "gradient",
                "posterior": "none",
                "warn": "raise",
                "oldest": "informative",
                "informative": "oldest",
                "every": "doubling",
                "adam": "lbfgs",
                "averager": "gp",
                "gp": "averager",
                "include": "exclude",
            }[v],
            tuple: lambda v, shift=-1.0 if "low" in name else 1.0: tuple(x + shift for x in v),
            type(None): lambda v: 3,
        }[type(value)](value)
        if name == "scales":  # one per input coordinate: (s, a) for GP^d and GP^r, s for GP^v
            new = (2.0,) * (cfg.state_dim + (0 if section == "value" else cfg.action_dim))
        if name == "lengthscale_fraction":  # a fraction of GP^r's scales: they come with it
            cfg = cfg.replace(reward_scales=(1.0,) * (cfg.state_dim + cfg.action_dim))
        got = getattr(getattr(cfg.replace(**{key: new}), section), name)
        assert got == new, key


def test_keyword_form_of_the_agent_builds_that_config():
    reward = QuadraticReward([1.0, 1.0], periodic=[0])
    kw = OnlineValueIteration(
        reward=reward,
        state_dim=2,
        action_low=[-5.0],
        action_high=[5.0],
        periodic=[0],
        seed=3,
        nu_dynamics=0.3,
        background=False,
    )
    cfg = base(periodic=(0,), seed=3, nu_dynamics=0.3, background=False)
    assert kw.config == cfg
    assert OnlineValueIteration(reward, cfg).config == cfg


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"gamma": 1.0}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"nu_dynamics": -1.0}, "nu_dynamics"),
        ({"nu_value": float("nan")}, "nu_value"),
        ({"epsilon": 1.5}, "epsilon"),
        ({"n_actions": 1}, "n_actions"),
        ({"capacity_value": 0}, "capacity_value"),
        ({"action_selection": "random"}, "action_selection"),
        ({"value_truncation": -1e-9}, "value_truncation"),
        ({"value_truncation": 2.0}, "value_truncation"),
        ({"projection": "literal"}, "projection"),
        ({"divergence": "ignore"}, "divergence"),
        ({"train_every": 0}, "train_every"),
        ({"background": "yes"}, "background"),
        ({"value_points": 5}, "value_points"),  # no state box to draw them in
        ({"periodic": (2,)}, "periodic"),
        ({"dynamics": {"nuu": 1.0}}, "dynamics"),
        ({"bogus": 1}, "settings"),
        # the settings deleted in the redesign are unknown now
        ({"variance_scale": 0.0}, "settings"),
        ({"bound_expected_value": True}, "settings"),
        ({"value_noise_ratio": 0.1}, "settings"),
        ({"dynamics_projection": "none"}, "settings"),
    ],
)
def test_bad_settings_are_rejected_naming_them(kwargs, name):
    with pytest.raises(InputValidationError, match=name):
        base(**kwargs)
    with pytest.raises(InputValidationError, match=name):
        OnlineValueIteration(
            QuadraticReward([1.0, 1.0]),
            state_dim=2,
            action_low=[-5.0],
            action_high=[5.0],
            **kwargs,
        )


def test_bad_boxes_are_rejected():
    with pytest.raises(InputValidationError, match="action_high"):
        AgentConfig.create(state_dim=1, action_low=[1.0], action_high=[0.0])
    with pytest.raises(InputValidationError, match="action_low"):
        AgentConfig.create(state_dim=1, action_low=[0.0, 1.0], action_high=[1.0])
    with pytest.raises(InputValidationError, match="state_high"):
        base(state_low=(0.0, 0.0), state_high=(1.0, -1.0))
    with pytest.raises(InputValidationError, match="state_low"):
        base(state_low=(0.0, 0.0))


def test_configs_are_frozen_and_replace_leaves_the_original():
    cfg = base()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gamma = 0.5  # type: ignore[misc]
    other = cfg.replace(gamma=0.5)
    assert cfg.gamma == 0.99 and other.gamma == 0.5


@pytest.mark.parametrize("cfg", [PENDULUM, BLIMP, base(capacity_value=40)])
def test_plain_data_round_trip(cfg):
    data = cfg.to_dict()
    assert json.loads(json.dumps(data)) == data  # plain data only
    assert AgentConfig.from_dict(data) == cfg
    with pytest.raises(InputValidationError, match="extra"):
        AgentConfig.from_dict({**data, "extra": 1})
    with pytest.raises(InputValidationError, match="value"):
        AgentConfig.from_dict({**data, "value": {**data["value"], "ratio": 0.1}})


def test_presets_hold_the_measured_defaults():
    """The values docs/experiments.md measured (one place: the preset configs)."""
    assert PENDULUM.gamma == 0.995 and PENDULUM.periodic == (0,)
    assert PENDULUM.dynamics == DynamicsConfig(nu=0.2, budget=150, eviction="informative")
    assert PENDULUM.value == ValueConfig(
        nu=0.2, budget=250, eviction="informative", noise_floor=30.0, preload=200
    )
    assert PENDULUM.actions == ActionConfig((-5.0,), (5.0,), grid_points=21)
    assert PENDULUM.state_low == (-math.pi, -6.0) and PENDULUM.state_high == (math.pi, 6.0)
    assert BLIMP.gamma == 0.9 and BLIMP.sweeps == 3 and BLIMP.value.preload == 100
    assert BLIMP.dynamics.nu == 0.04 and BLIMP.actions.grid_points == 41
    assert (
        pendulum_config() is PENDULUM
        and blimp_config(projection="none").dynamics.projection == "none"
    )


def test_preloaded_states_are_uniform_in_the_box_and_seeded():
    cfg = pendulum_config(seed=5)
    pts = cfg.initial_value_states()
    assert pts.shape == (200, 2)
    assert np.all(np.abs(pts[:, 0]) <= math.pi) and np.all(np.abs(pts[:, 1]) <= 6.0)
    # drawn coordinate by coordinate from default_rng(seed)
    rng = np.random.default_rng(5)
    expect = np.stack([rng.uniform(-math.pi, math.pi, 200), rng.uniform(-6.0, 6.0, 200)], -1)
    assert np.array_equal(pts, expect)
    agent = pendulum_agent(5, background=False)
    assert np.array_equal(agent.value.inputs.numpy(), pts)
    assert pendulum_config(value_points=0).initial_value_states() is None
    # roughly uniform: each quarter of the angle range holds about a quarter of 20,000 draws
    many = uniform_states(20_000, (-1.0, 0.0), (1.0, 2.0), np.random.default_rng(0))
    counts = np.histogram(many[:, 0], bins=4, range=(-1, 1))[0]
    assert np.all(np.abs(counts - 5000) < 4 * math.sqrt(5000 * 0.75))


def test_the_generic_agent_has_budgets_with_informative_eviction_by_default():
    cfg = base()
    assert (cfg.dynamics.budget, cfg.dynamics.eviction) == (150, "informative")
    assert (cfg.value.budget, cfg.value.eviction) == (250, "informative")
    assert base(capacity_dynamics=None).dynamics.budget is None  # unbounded on request
