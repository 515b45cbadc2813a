"""The agent's models as TensorBoard scalars, with tags named after the env's coordinates.

GP^d has one output per state coordinate (the change of that coordinate over one step) and one
input per state and action coordinate; GP^v has one output (the value) and the state as input.
With the pendulum's names ``("phi", "phi_dot")`` and ``("torque",)`` the tags are::

    support/dynamics, support/value                   support-set sizes
    value/target_min, value/target_max                GP^v's targets
    hyper/dynamics/phi_dot/lengthscale_phi            GP^d output phi_dot, input phi
    hyper/dynamics/phi_dot/lengthscale_torque         ... input torque
    hyper/dynamics/phi_dot/signal_var, .../noise_var
    hyper/dynamics/mll                                the exact marginal log likelihood
    hyper/value/lengthscale_phi, hyper/value/signal_var, hyper/value/noise_var, hyper/value/mll

Without names the coordinates are ``s0, s1, ...`` and the actions ``a0, a1, ...``.
:func:`model_tags` gives the names alone (``docs/tensorboard.md`` lists them).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.logging.base import Logger

__all__ = ["coordinate_names", "log_models", "model_tags"]


def coordinate_names(
    state_dim: int,
    action_dim: int,
    state_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The state and action names used in tags (``s0..``, ``a0..`` where none are given).

    Raises:
        InputValidationError: naming ``state_names`` / ``action_names`` of the wrong length or
            with repeated or empty names.
    """
    out = []
    for arg, names, n, prefix in (
        ("state_names", state_names, state_dim, "s"),
        ("action_names", action_names, action_dim, "a"),
    ):
        if names is None:
            out.append(tuple(f"{prefix}{i}" for i in range(n)))
            continue
        names = tuple(str(x) for x in names)
        if len(names) != n or len(set(names)) != n or not all(names):
            raise InputValidationError(
                f"{arg}: expected {n} distinct non-empty names, got {list(names)}"
            )
        out.append(names)
    if set(out[0]) & set(out[1]):
        raise InputValidationError("action_names: must differ from the state names")
    return out[0], out[1]


def model_tags(
    state_names: Sequence[str], action_names: Sequence[str]
) -> dict[str, dict[str, list[str]]]:
    """The hyperparameter tags :func:`log_models` writes, by model and output.

    Args:
        state_names: ``d`` names; action_names: ``da`` names.

    Returns:
        ``{"dynamics": {output: [tags]}, "value": {"value": [tags]}}``.
    """
    inputs = [*state_names, *action_names]
    dyn = {
        out: [f"hyper/dynamics/{out}/lengthscale_{i}" for i in inputs]
        + [f"hyper/dynamics/{out}/signal_var", f"hyper/dynamics/{out}/noise_var"]
        for out in state_names
    }
    val = [f"hyper/value/lengthscale_{i}" for i in state_names]
    val += ["hyper/value/signal_var", "hyper/value/noise_var"]
    return {"dynamics": dyn, "value": {"value": val}}


def log_models(
    agent: Any,
    logger: Logger,
    state_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
) -> None:
    """Record the support-set sizes, GP^v's target range and both GPs' hyperparameters and
    marginal likelihoods to ``logger`` (no dump), with named tags (module docs).

    Args:
        agent: an :class:`~torchgpvi.OnlineValueIteration`.
        logger: where the values go.
        state_names, action_names: the coordinates' names (default ``agent.state_names`` if
            set, else ``s0..``; ``a0..``).

    Raises:
        InputValidationError: naming ``state_names`` / ``action_names``.
    """
    cfg = agent.config
    if state_names is None:
        state_names = getattr(agent, "state_names", None)
    if action_names is None:
        action_names = getattr(agent, "action_names", None)
    sn, an = coordinate_names(cfg.state_dim, cfg.action_dim, state_names, action_names)
    tags = model_tags(sn, an)
    for name, gp in (("dynamics", agent.dynamics), ("value", agent.value)):
        logger.record(f"support/{name}", len(gp))
        if len(gp) == 0:
            continue
        if name == "value":
            logger.record("value/target_min", gp.targets.min())
            logger.record("value/target_max", gp.targets.max())
        h = gp.hyperparameters()
        for i, out_tags in enumerate(tags[name].values()):
            for j in range(h.lengthscale.shape[1]):
                logger.record(out_tags[j], h.lengthscale[i, j])
            logger.record(out_tags[-2], h.outputscale[i])
            logger.record(out_tags[-1], h.noise[i])
        if len(gp) >= 2:
            with torch.no_grad():
                logger.record(f"hyper/{name}/mll", gp.mll())
