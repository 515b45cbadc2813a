"""Checkpoints: a mid-run round trip continues bit-for-bit, atomic writes, weights_only loads,
foreign, corrupt and old files rejected, the configuration stored as plain data."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from torchgpvi import checkpoint
from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs import PaperPendulum
from torchgpvi.errors import CheckpointError, InputValidationError
from torchgpvi.presets import blimp_agent, pendulum_agent
from torchgpvi.rollout import rollout
from torchgpvi.testing import agent_state, assert_same_state


def run(agent, steps, seed=0, env=None):
    traj = rollout(env or PaperPendulum(), agent.act, learner=agent, max_steps=steps, seed=seed)
    return traj.actions, traj.states[-1]


def test_save_load_round_trip_mid_run(tmp_path):
    agent = pendulum_agent(
        2, background=False, value_points=30, action_selection="gradient", gradient_steps=3
    )
    run(agent, 25, seed=2)
    path = tmp_path / "agent.pt"
    agent.save(path)
    loaded = OnlineValueIteration.load(path)
    assert_same_state(agent_state(agent), agent_state(loaded))
    assert loaded.config == agent.config
    # the loaded agent continues exactly as the original: same exploration draws, same learning.
    # (Factors are derived state: the original's were extended incrementally and differ from a
    # fresh factorisation by round-off, which can flip an argmax; refactorise both.)
    agent.dynamics.gp.refresh()
    agent.value.gp.refresh()
    env1, env2 = PaperPendulum(), PaperPendulum()
    a1, s1 = run(agent, 15, seed=9, env=env1)
    a2, s2 = run(loaded, 15, seed=9, env=env2)
    assert np.array_equal(a1, a2) and np.array_equal(s1, s2)
    assert torch.equal(agent.value.targets, loaded.value.targets)
    # weights_only: a plain torch.load with weights_only=True reads it
    ck = torch.load(path, weights_only=True)
    assert ck["format"] == "torchgpvi.OnlineValueIteration"


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    agent = pendulum_agent(0, background=False, value_points=10)
    path = tmp_path / "agent.pt"
    agent.save(path)
    good = path.read_bytes()
    run(agent, 5)

    def crash(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        agent.save(path)
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["agent.pt"]


def test_corrupt_and_foreign_checkpoints_are_rejected_without_running_code(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match="path"):
        OnlineValueIteration.load(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not a torchgpvi"):
        OnlineValueIteration.load(foreign)
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": "torchgpvi.OnlineValueIteration", "x": Evil()}, f)
    with pytest.raises(CheckpointError):
        OnlineValueIteration.load(evil)
    assert not marker.exists()
    truncated = tmp_path / "trunc.pt"
    agent = pendulum_agent(0, background=False, value_points=5)
    agent.save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(CheckpointError):
        OnlineValueIteration.load(truncated)


def test_the_config_is_stored_as_plain_data_and_old_versions_are_named(tmp_path):
    agent = blimp_agent(1, background=False, projection="none", capacity_dynamics=50)
    path = tmp_path / "a.pt"
    agent.save(path)
    ck = torch.load(path, weights_only=True)
    assert ck["version"] == checkpoint.VERSION and ck["config"] == agent.config.to_dict()
    loaded = OnlineValueIteration.load(path)
    assert loaded.config == agent.config and loaded.dynamics.projection == "none"
    assert loaded.dynamics.capacity == 50
    old = tmp_path / "v1.pt"
    torch.save({**ck, "version": 1}, old)
    with pytest.raises(CheckpointError, match="version 1"):
        OnlineValueIteration.load(old)
    with pytest.raises(FileNotFoundError):
        OnlineValueIteration.load(tmp_path / "missing.pt")


def test_the_value_guard_counters_survive_a_round_trip(tmp_path):
    agent = pendulum_agent(0, background=False, value_points=10)
    agent.guard.reward_scale, agent.guard.divergences = 12.5, 3
    agent.save(tmp_path / "a.pt")
    loaded = OnlineValueIteration.load(tmp_path / "a.pt")
    assert loaded.guard.reward_scale == 12.5 and loaded.divergences == 3


def test_a_checksum_rejects_every_single_bit_flip_that_changes_the_models(tmp_path):
    """40 single bits flipped at seeded random positions of the file: each either fails to load
    (CheckpointError) or, where the bit lies in zip bookkeeping that does not reach the data,
    loads the very same agent. None loads different numbers."""
    agent = pendulum_agent(0, background=False, value_points=10)
    run(agent, 20)
    path = tmp_path / "agent.pt"
    agent.save(path)
    good = path.read_bytes()
    reference = agent_state(OnlineValueIteration.load(path))
    rng = np.random.default_rng(0)
    rejected = 0
    for pos in rng.choice(len(good), size=40, replace=False):
        bad = bytearray(good)
        bad[pos] ^= 1 << int(rng.integers(8))
        flipped = tmp_path / f"flip{pos}.pt"
        flipped.write_bytes(bytes(bad))
        try:
            loaded = OnlineValueIteration.load(flipped)
        except CheckpointError:
            rejected += 1
            continue
        assert_same_state(reference, agent_state(loaded))
    assert rejected >= 20  # most of the file is tensor data


def test_a_changed_number_with_an_intact_container_is_refused_by_the_checksum(tmp_path):
    agent = pendulum_agent(0, background=False, value_points=10)
    run(agent, 10)
    path = tmp_path / "agent.pt"
    agent.save(path)
    ck = torch.load(path, weights_only=True)
    key = next(k for k, v in ck["state_dict"].items() if v.is_floating_point() and v.numel())
    ck["state_dict"][key] = ck["state_dict"][key].clone()
    ck["state_dict"][key].view(-1)[0] += 1e-9  # a valid file, a wrong number
    torch.save(ck, path)
    with pytest.raises(CheckpointError, match="checksum"):
        OnlineValueIteration.load(path)
    # a version-2 file (no checksum) is still read
    agent.save(path)
    v2 = {k: v for k, v in torch.load(path, weights_only=True).items() if k != "sha256"}
    v2["version"] = 2
    torch.save(v2, tmp_path / "v2.pt")
    assert_same_state(
        agent_state(agent), agent_state(OnlineValueIteration.load(tmp_path / "v2.pt"))
    )


def test_save_creates_missing_folders(tmp_path):
    agent = pendulum_agent(0, background=False, value_points=5)
    path = tmp_path / "runs" / "deep" / "agent.pt"
    agent.save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["agent.pt"]
    assert OnlineValueIteration.load(path).num_steps == agent.num_steps


@pytest.mark.parametrize("device", ["cuda:99", "mps", "not-a-device"])
def test_a_missing_device_at_load_blames_the_device_not_the_file(tmp_path, device):
    agent = pendulum_agent(0, background=False, value_points=5)
    path = tmp_path / "agent.pt"
    agent.save(path)
    with pytest.raises(InputValidationError, match="^device: ") as info:
        OnlineValueIteration.load(path, device=device)
    assert "checkpoint" not in str(info.value) and str(path) not in str(info.value)
    # the device is checked before the file is read: a missing file still blames the device
    with pytest.raises(InputValidationError, match="^device: "):
        OnlineValueIteration.load(tmp_path / "missing.pt", device=device)
