"""``agent.to(device, dtype)`` (``.double()``, ``.float()``, ``.cuda()``): every tensor moves and
every cache derived from the models follows, so the moved agent computes what a fresh agent
with the same models computes; bad targets and running learners are refused before anything
moves."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import InputValidationError
from torchgpvi.presets import pendulum_agent
from torchgpvi.rollout import rollout
from torchgpvi.testing import agent_state, assert_same_state, devices


def run(agent, steps, seed):
    traj = rollout(PaperPendulum(), agent.act, learner=agent, max_steps=steps, seed=seed)
    return traj.actions, traj.states[-1]


def _learned(tmp_path, steps=25):
    agent = pendulum_agent(3, background=False, value_points=30, train_every=10)
    run(agent, steps, seed=3)
    path = tmp_path / "agent.pt"
    agent.save(path)
    return agent, path


def _floating(agent):
    return [t for t in agent.state_dict().values() if torch.is_tensor(t) and t.is_floating_point()]


def test_a_move_to_where_the_agent_is_changes_nothing(tmp_path):
    agent, path = _learned(tmp_path)
    twin = OnlineValueIteration.load(path)  # fresh factorisations, as after a move
    assert agent.to("cpu", torch.float64) is agent
    assert_same_state(agent_state(agent), agent_state(twin))
    a1, s1 = run(agent, 15, seed=8)
    a2, s2 = run(twin, 15, seed=8)
    assert np.array_equal(a1, a2) and np.array_equal(s1, s2)  # bit for bit
    assert_same_state(agent_state(agent), agent_state(twin))


def test_float32_moves_every_tensor_and_the_backup_follows(tmp_path):
    agent, path = _learned(tmp_path)
    twin = OnlineValueIteration.load(path)  # stays float64
    agent.float()
    assert agent.dtype == torch.float32 and agent.device == torch.device("cpu")
    assert all(t.dtype == torch.float32 for t in _floating(agent))
    for gp in (agent.dynamics, agent.value):
        assert gp.inputs.dtype == gp.targets.dtype == torch.float32
    states = twin.value.inputs[:12]
    with torch.no_grad():
        q64, _ = twin.q_function(states.unsqueeze(1), twin.action_grid.unsqueeze(0))
        q32, _ = agent.q_function(states.float().unsqueeze(1), agent.action_grid.unsqueeze(0))
        b64 = twin.q_function.backup(twin.value.inputs, twin.action_grid)
        b32 = agent.q_function.backup(agent.value.inputs, agent.action_grid)
    assert q32.dtype == torch.float32 and b32.q.dtype == torch.float32
    scale = q64.abs().max()
    assert (q32.double() - q64).abs().max() <= 1e-3 * scale
    assert (b32.q.double() - b64.q).abs().max() <= 1e-3 * b64.q.abs().max()
    run(agent, 12, seed=5)  # acts, projects, adds, sweeps and trains in float32
    assert all(t.dtype == torch.float32 for t in _floating(agent))
    agent.double()  # and back: float64 again throughout
    assert agent.dtype == torch.float64 and all(t.dtype == torch.float64 for t in _floating(agent))
    run(agent, 3, seed=6)


@pytest.mark.skipif("cuda" not in devices(), reason="no CUDA device")
def test_a_move_to_cuda_computes_what_the_cpu_agent_computes(tmp_path):
    agent, path = _learned(tmp_path)
    twin = OnlineValueIteration.load(path)
    agent.cuda()
    assert agent.device.type == "cuda" and agent.value.inputs.is_cuda
    with torch.no_grad():
        b = agent.q_function.backup(agent.value.inputs, agent.action_grid)
        ref = twin.q_function.backup(twin.value.inputs, twin.action_grid)
    torch.testing.assert_close(b.q.cpu(), ref.q, rtol=1e-9, atol=1e-9 * ref.q.abs().max())
    run(agent, 5, seed=4)


def test_a_bad_dtype_is_refused_before_anything_moves(tmp_path):
    agent, _ = _learned(tmp_path, steps=12)
    before = agent_state(agent)
    with pytest.raises(InputValidationError, match="dtype"):
        agent.half()
    with pytest.raises(InputValidationError, match="dtype"):
        agent.to(torch.complex128)
    assert agent.dtype == torch.float64
    assert_same_state(before, agent_state(agent))
    run(agent, 3, seed=1)  # still works


def test_a_running_learner_is_named_and_after_stopping_the_move_works():
    agent = pendulum_agent(4, value_points=30, background=True)  # a learner process runs
    try:
        with pytest.raises(InputValidationError, match="stop_learning"):
            agent.float()
        assert agent.dtype == torch.float64
        assert all(t.dtype == torch.float64 for t in _floating(agent))
        agent.stop_learning()
        agent.float()
        agent.start_learning()  # a learner on the float32 models
        s = np.array([np.pi, 0.0])
        for _ in range(3):
            a = agent.act(s)
            agent.observe(s, a, s)
        assert agent.act(s).shape == (1,)
    finally:
        agent.close()
