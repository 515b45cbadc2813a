"""Eq. 9 that contact cannot poison: an env reports a step a state bound decided in
``info["constrained"]``, the rollout passes it on, and with ``dynamics.constrained="exclude"``
the agent keeps such transitions out of GP^d, with either learner (GP^v and the sweeps go on);
the default (``"include"``, the paper) learns them as before."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.envs import Blimp
from torchgpvi.errors import InputValidationError
from torchgpvi.presets import blimp_agent
from torchgpvi.rollout import rollout


def _quiet_blimp(**kw) -> Blimp:
    return Blimp(process_noise_std=0.0, sensor_noise_d=0.0, sensor_noise_v=0.0, **kw)


def test_the_blimp_reports_a_step_that_ends_at_a_bound_and_only_then():
    env = _quiet_blimp()
    env.reset(seed=0, options={"h": 0.0})
    _, _, _, _, info = env.step(np.array([-1.0]))  # pushed onto the floor: stays there
    assert info["constrained"] and float(info["true_state"][0]) == 0.0  # the altitude h
    _, _, _, _, info = env.step(np.array([1.0]))  # lifting off the floor: free dynamics
    assert not info["constrained"] and float(info["true_state"][0]) > 0.0
    env.reset(seed=0, options={"h": 2.0})
    for _ in range(5):  # hovering mid-air
        _, _, _, _, info = env.step(np.array([0.0]))
        assert not info["constrained"]
    env.reset(seed=0, options={"h": 0.05})
    flags = []
    for _ in range(10):  # sinks onto the floor at full downward thrust
        flags.append(env.step(np.array([-1.0]))[4]["constrained"])
    assert not flags[0] and flags[-1] and flags == sorted(flags)  # once down, it stays


EXCLUDE = {"dynamics_constrained": "exclude"}


def _agent(background: bool = False, **kw):
    agent = blimp_agent(0, background=background, **{**EXCLUDE, **kw})
    rollout(_quiet_blimp(), agent.act, learner=agent, max_steps=12, seed=0, options={"h": 1.0})
    agent.wait_learning()
    return agent


def _gp_d(agent):
    d = agent.dynamics
    return len(d), d.n_projected, d.inputs.clone(), d.targets.clone()


def test_a_constrained_transition_leaves_gp_d_unchanged_and_gp_v_learns():
    agent = _agent()
    n, proj, X, Y = _gp_d(agent)
    sweeps, steps = agent.num_sweeps, agent.num_steps
    s = np.array([2.0, 0.0])  # on the floor (d = h* = 2), full downward thrust: v stays 0
    info = agent.observe(s, np.array([-1.0]), s, constrained=True)
    assert info.added_dynamics is None and agent.num_constrained == 1
    assert (len(agent.dynamics), agent.dynamics.n_projected) == (n, proj)
    assert torch.equal(agent.dynamics.inputs, X) and torch.equal(agent.dynamics.targets, Y)
    assert agent.num_sweeps == sweeps + agent.config.sweeps and agent.num_steps == steps + 1
    # the same transition as free dynamics changes GP^d (added, or folded in by eq. 9)
    info = agent.observe(s, np.array([-1.0]), s)
    assert info.added_dynamics is not None
    assert len(agent.dynamics) != n or not torch.equal(agent.dynamics.targets, Y)
    with pytest.raises(InputValidationError, match="constrained"):
        agent.observe(s, np.array([-1.0]), s, constrained="yes")
    assert agent.num_steps == steps + 2  # the rejected call changed nothing


def test_the_learner_process_keeps_a_constrained_transition_out_of_gp_d_too():
    """The flag travels with the transition to the learner process: the adopted GP^d is
    unchanged by constrained transitions while GP^v's sweeps go on, and a free transition
    changes it; after stopping, the in-process learner counts them."""
    agent = _agent(background=True)
    try:
        n, proj, X, Y = _gp_d(agent)
        y_v = agent.value.targets.clone()
        s = np.array([2.0, 0.0])
        agent.observe(s, np.array([-1.0]), s, constrained=True)
        agent.observe(s, np.array([-0.5]), s, constrained=True)
        agent.wait_learning()
        assert agent.learner_stats.transitions == agent.num_steps
        assert (len(agent.dynamics), agent.dynamics.n_projected) == (n, proj)
        assert torch.equal(agent.dynamics.inputs, X) and torch.equal(agent.dynamics.targets, Y)
        assert not torch.equal(agent.value.targets, y_v)  # the sweeps went on
        agent.observe(s, np.array([-1.0]), s)
        agent.wait_learning()
        assert len(agent.dynamics) != n or not torch.equal(agent.dynamics.targets, Y)
        agent.stop_learning()  # nothing pending: the in-process learner from here
        agent.observe(s, np.array([-1.0]), s, constrained=True)
        assert agent.num_constrained == 1  # counted where it is learned
    finally:
        agent.close()


def test_a_flight_on_the_floor_keeps_floor_transitions_out_of_gp_d():
    """A blimp so heavy that it sits on the floor: every transition the env marks
    constrained is kept out, and GP^d holds no support input that ended on the floor."""
    agent = blimp_agent(0, background=False, **EXCLUDE)
    env = _quiet_blimp(mass_change=0.2, mass_change_time=0.0)
    run = rollout(env, agent.act, learner=agent, max_steps=20, seed=0, options={"h": 0.3})
    n_constrained = sum(bool(i.get("constrained", False)) for i in run.infos[1:])
    assert n_constrained > 10 and agent.num_constrained == n_constrained
    assert len(agent.dynamics) == 20 - n_constrained - agent.dynamics.n_projected


def test_by_default_a_constrained_transition_is_learned_as_the_paper_does_and_counted():
    agent = blimp_agent(0, background=False)
    assert agent.config.dynamics.constrained == "include"
    ref = blimp_agent(0, background=False)
    s = np.array([2.0, 0.0])
    a = agent.observe(s, np.array([-1.0]), s, constrained=True)
    b = ref.observe(s, np.array([-1.0]), s)
    assert a.added_dynamics == b.added_dynamics is True and agent.num_constrained == 1
    assert torch.equal(agent.dynamics.targets, ref.dynamics.targets)
    with pytest.raises(InputValidationError, match="dynamics_constrained"):
        blimp_agent(0, background=False, dynamics_constrained="drop")
