"""Agent checkpoints: written atomically, read with ``weights_only=True``, device-neutral.

A checkpoint is a plain dictionary of tensors, numbers, strings and lists (no pickled classes):

* ``format`` (:data:`FORMAT`) and ``version`` (:data:`VERSION`);
* ``config``: :meth:`~torchgpvi.config.AgentConfig.to_dict` of the agent's configuration;
* ``dtype``, ``reward`` (the built-in reward classes by name and buffers; ``custom`` otherwise);
* ``state_dict`` (support sets, hyperparameters, buffers; on the CPU), ``rng`` (the agent's
  generator state), ``num_steps`` and ``guard`` (the value guard's counters);
* ``sha256``: a checksum of all of the above (every tensor's bytes, every key and value), so
  that a corrupted file is refused rather than loaded with wrong numbers (a flipped bit in a
  tensor's data is invisible to the zip container ``torch.load`` reads).

Version 2 (no checksum) is still read; version 1 (before the nested configuration) is refused
with a :class:`CheckpointError` that names it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from typing import Any

import torch

from torchgpvi import _validation as V
from torchgpvi.errors import CheckpointError, InputValidationError, TorchGPVIError
from torchgpvi.learned_reward import follow_rewards
from torchgpvi.logging import Logger
from torchgpvi.rewards import QuadraticReward, Reward, SaturatingReward

__all__ = [
    "Checkpointing",
    "FORMAT",
    "VERSION",
    "checksum",
    "payload",
    "read",
    "restore",
    "reward_from_spec",
    "reward_spec",
    "to_cpu",
    "write",
]

FORMAT = "torchgpvi.OnlineValueIteration"
VERSION = 3
_READABLE = (2, 3)  # 2: the same data without the checksum
_REWARDS: dict[str, type[Reward]] = {
    "QuadraticReward": QuadraticReward,
    "SaturatingReward": SaturatingReward,
}


def to_cpu(obj: Any) -> Any:
    """Tensors in nested dicts/lists/tuples detached and moved to the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def reward_spec(reward: Reward) -> dict[str, object]:
    """Plain data that rebuilds a built-in reward (``{"type": "custom"}`` for other classes;
    ``{"type": "learned"}`` for a learned reward, whose GP^r is in the state dict)."""
    if getattr(reward, "learned", False):
        return {"type": "learned"}
    if type(reward) not in _REWARDS.values():
        return {"type": "custom"}
    return {
        "type": type(reward).__name__,
        "weights": reward.weights.detach().cpu().clone(),
        "target": reward.target.detach().cpu().clone(),
        "periodic": list(reward.periodic),
    }


def reward_from_spec(spec: dict[str, Any], dtype: torch.dtype) -> Reward | None:
    """Inverse of :func:`reward_spec` (``None`` for a learned reward: the agent builds GP^r
    and its state dict fills it).

    Raises:
        CheckpointError: for a custom reward (it cannot be rebuilt: pass ``reward=``).
    """
    if spec["type"] == "learned":
        return None
    if spec["type"] == "custom":
        raise CheckpointError("reward: the agent was saved with a custom reward; pass reward=")
    cls = _REWARDS[spec["type"]]
    return cls(spec["weights"], spec["target"], periodic=spec["periodic"], dtype=dtype)


def _feed(h: Any, obj: Any) -> None:
    """Feed ``obj`` to the hash ``h`` canonically (types, shapes, bytes, sorted keys)."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(b"D%d" % len(obj))
        for key in sorted(obj, key=repr):
            _feed(h, key)
            _feed(h, obj[key])
    elif isinstance(obj, (list, tuple)):
        h.update(b"L%d" % len(obj))
        for v in obj:
            _feed(h, v)
    else:
        h.update(repr((type(obj).__name__, obj)).encode())


def checksum(payload: dict[str, Any]) -> str:
    """The SHA-256 of a checkpoint's data (without ``format``, ``version``, ``sha256``)."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k not in ("format", "version", "sha256")})
    return h.hexdigest()


def write(payload: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write ``payload`` (with ``format``, ``version`` and its ``sha256`` added) atomically to
    ``path``, creating missing folders (as Stable-Baselines3's ``save`` does).

    A temporary file in the same folder is written, flushed and fsynced, then renamed over
    ``path``; on any failure it is removed and ``path`` is untouched.
    """
    payload = {"format": FORMAT, "version": VERSION, "sha256": checksum(payload), **payload}
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pt", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint with ``torch.load(..., weights_only=True)`` onto the CPU.

    Raises:
        FileNotFoundError: if there is no such file.
        CheckpointError: if it is corrupt (unreadable, or its checksum does not match), foreign
            or of another version (naming it).
    """
    try:
        ck = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise CheckpointError(
            f"path: {path} is not a readable torchgpvi checkpoint ({exc})"
        ) from exc
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"path: {path} is not a torchgpvi agent checkpoint")
    if ck.get("version") not in _READABLE:
        raise CheckpointError(
            f"path: checkpoint version {ck.get('version')} is not supported (this torchgpvi "
            f"reads version {VERSION}; version 1 predates the nested AgentConfig: retrain, or "
            "load it with torchgpvi 0.1)"
        )
    if ck["version"] >= 3 and ck.get("sha256") != checksum(ck):
        raise CheckpointError(
            f"path: {path} is corrupted (its SHA-256 checksum does not match its contents)"
        )
    return ck


def payload(agent: Any) -> dict[str, Any]:
    """An agent's state as a checkpoint's plain data (without ``format``/``version``)."""
    return {
        "config": agent.config.to_dict(),
        "dtype": str(agent.dtype).removeprefix("torch."),
        "reward": reward_spec(agent.reward),
        "state_dict": to_cpu(agent.state_dict()),
        "rng": agent.generator.get_state(),
        "num_steps": agent.num_steps,
        "guard": agent.guard.state_dict(),
    }


def restore(
    cls: Any,
    ck: dict[str, Any],
    reward: Reward | None = None,
    device: torch.device | str | None = None,
    logger: Any = None,
    **overrides: Any,
) -> Any:
    """Rebuild an agent of class ``cls`` from :func:`payload` data.

    Args:
        ck: the data (a read checkpoint, or what a learner process was started with: it may also
            hold ``reward_module`` and ``device``).
        reward: the reward (required for a custom reward class not in ``ck``).
        device: where to put the models (default: ``ck["device"]`` or the CPU).
        logger: the agent's logger.
        **overrides: settings changed from the stored configuration.
    """
    from torchgpvi.config import AgentConfig

    config = AgentConfig.from_dict(ck["config"])
    if overrides:
        config = config.replace(**overrides)
    dtype = getattr(torch, ck["dtype"])
    reward = reward if reward is not None else ck.get("reward_module")
    if reward is None and ck["reward"]["type"] != "learned":
        reward = reward_from_spec(ck["reward"], dtype)
    device = device if device is not None else ck.get("device", "cpu")
    agent = cls(reward, config.replace(background=False), device=device, dtype=dtype, logger=logger)
    agent.load_state_dict(ck["state_dict"])
    agent.generator.set_state(ck["rng"])
    agent.num_steps = int(ck["num_steps"])
    agent.learner_stats.transitions = agent.num_steps
    agent.guard.load_state_dict(ck["guard"])
    agent.config = config
    follow_rewards(agent)  # a learned reward's observed range sets the guard's bounds
    if config.background:
        agent.start_learning()
    return agent


class Checkpointing:
    """``save``, ``load`` and ``from_payload`` for an agent (a base of
    :class:`~torchgpvi.OnlineValueIteration`; the file format is this module's)."""

    wait_learning: Any

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a checkpoint atomically (:mod:`torchgpvi.checkpoint`), creating missing
        folders; with the process learner, after waiting for it (:meth:`wait_learning`), so
        that the checkpoint's models and step count match.

        It holds the configuration as plain data, the support sets, the hyperparameters, the
        generator's state, the step counter, the value guard's counters and a checksum; it
        loads with ``torch.load(..., weights_only=True)``.

        Raises:
            LearnerError, LearnerTimeoutError: the learner could not be waited for; nothing is
                written.
        """
        self.wait_learning()
        write(payload(self), path)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        reward: Reward | None = None,
        device: torch.device | str = "cpu",
        logger: Logger | None = None,
        **overrides: Any,
    ) -> Any:
        """Load a checkpoint written by :meth:`save` (``weights_only=True``: never runs code).

        Args:
            path: the file.
            reward: required if the agent was saved with a custom reward class.
            device: where to put the models (checked first: a device this machine lacks is an
                error naming ``device``, not the file).
            logger: logger of the loaded agent.
            **overrides: settings to change on the loaded agent (e.g. ``projection="none"``;
                see :meth:`~torchgpvi.config.AgentConfig.replace`). The support sets and
                hyperparameters are loaded as saved.

        Raises:
            InputValidationError: naming ``device`` if it does not exist here.
            CheckpointError: if the file is corrupt (its checksum), foreign or of another
                version.
        """
        device = V.check_device(device)
        ck = read(path)
        try:
            agent = restore(cls, ck, reward, device, logger, **overrides)
        except (CheckpointError, InputValidationError, TorchGPVIError):
            raise
        except Exception as exc:
            raise CheckpointError(f"path: {path} holds an inconsistent checkpoint ({exc})") from exc
        return agent

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> Any:
        """The agent a learner process rebuilds from :func:`~torchgpvi.checkpoint.payload`
        data (in-process learning)."""
        return restore(cls, payload)
