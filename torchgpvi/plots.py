"""Figures for dashboards and docs (matplotlib is optional: ``pip install torchgpvi[plot]``).

Every function returns a matplotlib ``Figure``; :func:`available` tells whether matplotlib is
installed, so callers can skip figures without it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

if TYPE_CHECKING:  # pragma: no cover
    from torchgpvi.agent import OnlineValueIteration

__all__ = ["available", "value_and_policy_figure", "trajectory_figure"]


def available() -> bool:
    """Whether matplotlib can be imported."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def value_and_policy_figure(
    agent: OnlineValueIteration,
    bounds: tuple[tuple[float, float], tuple[float, float]] = ((-math.pi, math.pi), (-8.0, 8.0)),
    resolution: int = 61,
    labels: tuple[str, str] = ("phi (rad)", "phi_dot (rad/s)"),
) -> Any:
    """Two panels over a 2-D state space: the GP^v mean with its support states, and the greedy
    (grid-argmax) policy with the GP^d support projected onto the state plane."""
    plt = _plt()
    (x0, x1), (y0, y1) = bounds
    xs = np.linspace(x0, x1, resolution)
    ys = np.linspace(y0, y1, resolution)
    X, Y = np.meshgrid(xs, ys)
    S = torch.as_tensor(
        np.stack([X.ravel(), Y.ravel()], -1), dtype=agent.dtype, device=agent.device
    )
    with torch.no_grad():
        V = agent.value.predict(S)[0].cpu().numpy().reshape(X.shape)
        q, _ = agent.q_function(S.unsqueeze(1), agent.action_grid.unsqueeze(0))
        A = agent.action_grid[q.argmax(dim=1), 0].cpu().numpy().reshape(X.shape)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    im = axes[0].pcolormesh(X, Y, V, shading="auto", cmap="viridis")
    fig.colorbar(im, ax=axes[0], label="V(s)")
    sv = agent.value.inputs.cpu().numpy()
    if len(sv):
        axes[0].scatter(sv[:, 0], sv[:, 1], s=6, c="white", edgecolors="k", linewidths=0.3)
    axes[0].set_title(f"value function, |D^v| = {len(sv)}")
    im = axes[1].pcolormesh(X, Y, A, shading="auto", cmap="coolwarm")
    fig.colorbar(im, ax=axes[1], label="greedy action")
    sd = agent.dynamics.inputs.cpu().numpy()
    if len(sd):
        axes[1].scatter(sd[:, 0], sd[:, 1], s=6, c="k", marker="x", linewidths=0.5)
    axes[1].set_title(f"greedy policy, |D^d| = {len(sd)}")
    for ax in axes:
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    return fig


def trajectory_figure(
    states: np.ndarray, dt: float = 0.1, title: str = "evaluation run", labels=("phi", "phi_dot")
) -> Any:
    """The coordinates of a ``T x d`` trajectory over time."""
    plt = _plt()
    t = np.arange(len(states)) * dt
    fig, ax = plt.subplots(figsize=(6, 3), constrained_layout=True)
    for j in range(states.shape[1]):
        ax.plot(t, states[:, j], label=labels[j] if j < len(labels) else f"s{j}")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right")
    ax.set_title(title)
    return fig
