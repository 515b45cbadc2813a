"""Searching the action for one Q function beyond its grid: eq. 2's argmax refined.

* :func:`grid_vertex`: the grid argmax moved to its parabola's vertex along each action axis
  (free: the grid's Q-values are at hand);
* :func:`refine_greedy`: ``act``'s refinement of one state's grid argmax (the two above);
* :func:`refine_actions`: projected gradient ascent on ``Q(s, a)`` in ``a`` through the
  differentiable moments (the design card's "actions optimised by gradient").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from torchgpvi.config_sections import ActionConfig
    from torchgpvi.value_iteration import QFunction

__all__ = ["grid_vertex", "refine_actions", "refine_greedy"]


def grid_vertex(
    q: torch.Tensor, grid: torch.Tensor, points: int, low: torch.Tensor, high: torch.Tensor
) -> torch.Tensor:
    """The grid argmax of ``q`` moved to the vertex of the parabola through it and its two
    neighbours along each action axis: a free warm start for :func:`refine_actions`.

    Along axis ``k`` with ``q_-``, ``q_0``, ``q_+`` at the argmax and its neighbours, the
    vertex lies ``(q_- - q_+) / (2 (q_- - 2 q_0 + q_+))`` grid steps from the argmax (within
    half a step, since ``q_0`` is the largest); at the box's edge, or where the three are not
    concave, it stays. Tensor operations only: no host sync.

    Args:
        q: ``p`` Q-values on ``grid``, ``p = points^da`` in the agent's ``meshgrid(ij)`` order.
        grid: ``p x da`` the action grid.
        points: points per action dimension.
        low, high: ``da`` bounds.

    Returns:
        ``da``: the warm-start action.
    """
    da = grid.shape[-1]
    idx = q.argmax()
    a = grid[idx].clone()
    step = (high - low) / (points - 1)
    for k in range(da):  # da is small (one or two action dimensions)
        stride = points ** (da - 1 - k)
        i_k = (idx // stride) % points
        lo_i = idx - stride * (i_k > 0).to(idx.dtype)
        hi_i = idx + stride * (i_k < points - 1).to(idx.dtype)
        qm, q0, qp = q[lo_i], q[idx], q[hi_i]
        curv = qm - 2.0 * q0 + qp
        inside = (i_k > 0) & (i_k < points - 1) & (curv < 0)
        off = torch.where(inside, 0.5 * (qm - qp) / torch.where(inside, curv, -1.0), 0.0)
        a[k] = a[k] + off.clamp(-0.5, 0.5) * step[k]
    return torch.minimum(torch.maximum(a, low), high)


def refine_actions(
    qf: QFunction,
    states: torch.Tensor,
    actions: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    *,
    steps: int = 20,
    lr: float = 0.05,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradient ascent on ``Q(s, a)`` in ``a``, projected onto ``[low, high]``.

    Adam on the action, with the learning rate relative to the action range; the best point
    visited is returned, so the result is never worse than the start.

    Args:
        qf: the Q-function.
        states: ``m x d``.
        actions: ``m x da`` starting actions (e.g. the grid argmax).
        low, high: ``da`` bounds.
        steps: ascent steps.
        lr: Adam step size as a fraction of ``high - low``.

    Returns:
        ``(actions, q)``: ``m x da`` refined actions and their ``m`` Q-values.
    """
    span = (high - low).clamp_min(1e-12)
    u = ((actions - low) / span).detach().clone().requires_grad_(True)  # unit box
    opt = torch.optim.Adam([u], lr=lr)
    best_q = torch.full(actions.shape[:-1], -torch.inf, dtype=actions.dtype, device=actions.device)
    best_a = actions.detach().clone()

    def keep_best(a: torch.Tensor, q: torch.Tensor) -> None:
        nonlocal best_q, best_a
        better = q > best_q
        best_q = torch.where(better, q, best_q)
        best_a = torch.where(better.unsqueeze(-1), a, best_a)

    with torch.enable_grad():
        for _ in range(steps):
            opt.zero_grad(set_to_none=True)
            a = low + u * span
            q, _ = qf(states, a)
            keep_best(a.detach(), q.detach())
            (-q.sum()).backward()
            opt.step()
            with torch.no_grad():
                u.clamp_(0.0, 1.0)
    with torch.no_grad():
        a = low + u * span
        keep_best(a, qf(states, a)[0])
    return best_a, best_q


def refine_greedy(
    qf: QFunction,
    state: torch.Tensor,
    q: torch.Tensor,
    grid: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    acts: ActionConfig,
) -> torch.Tensor:
    """One state's grid argmax refined: moved to its parabola's vertex (:func:`grid_vertex`),
    then ``acts.gradient_steps`` projected Adam steps on ``Q`` (:func:`refine_actions`); the
    grid argmax where that is not better. No host sync.

    Args:
        qf: the Q-function.
        state: ``d``.
        q: ``p`` Q-values of ``state`` on ``grid`` (``p x da``).
        low, high: ``da`` bounds, on ``grid``'s device (the agent's buffers: no copy per call).
        acts: the action settings (points per dimension, steps, step size).

    Returns:
        ``da``.
    """
    with torch.no_grad():
        start = grid_vertex(q, grid, acts.grid_points, low, high)
    refined, q_ref = refine_actions(
        qf,
        state.unsqueeze(0),
        start.unsqueeze(0),
        low,
        high,
        steps=acts.gradient_steps,
        lr=acts.gradient_lr,
    )
    return torch.where(q_ref[0] > q.max(), refined[0], grid[q.argmax()])
