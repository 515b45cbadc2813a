"""Gradient action selection: the parabola-vertex warm start against closed forms, and act's
refined action never worse than the grid argmax."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.presets import pendulum_agent
from torchgpvi.value_iteration import grid_vertex


def _grid(points: int, low: list[float], high: list[float]) -> torch.Tensor:
    axes = [torch.linspace(lo, hi, points, dtype=torch.float64) for lo, hi in zip(low, high)]
    mesh = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([m.reshape(-1) for m in mesh], dim=-1)


@pytest.mark.parametrize("da", [1, 2])
def test_the_vertex_of_a_quadratic_q_is_its_optimum(da):
    """On a separable quadratic the per-axis parabola through the argmax and its neighbours is
    the function itself: the vertex is the true optimum (off the grid)."""
    low, high = [-1.0] * da, [1.0] * da
    grid = _grid(9, low, high)
    opt = torch.tensor([0.37, -0.61][:da], dtype=torch.float64)
    q = -((grid - opt) ** 2 * torch.tensor([1.0, 3.0][:da])).sum(-1)
    a = grid_vertex(q, grid, 9, torch.tensor(low), torch.tensor(high))
    torch.testing.assert_close(a, opt, rtol=0, atol=1e-12)


def test_the_vertex_stays_at_an_edge_argmax_and_in_the_box():
    grid = _grid(5, [-1.0], [1.0])
    q = grid[:, 0] * 2.0  # increasing: the argmax is the upper edge
    a = grid_vertex(q, grid, 5, torch.tensor([-1.0]), torch.tensor([1.0]))
    assert a.tolist() == [1.0]
    flat = torch.zeros(5, dtype=torch.float64)  # not concave: no move
    assert grid_vertex(flat, grid, 5, torch.tensor([-1.0]), torch.tensor([1.0])).tolist() == [-1.0]


def test_gradient_selection_is_never_worse_than_the_grid_and_better_on_a_coarse_one():
    grid_agent = pendulum_agent(0, background=False, value_points=60, n_actions=5)
    rng = np.random.default_rng(0)
    for _ in range(30):
        s = rng.uniform([-3.0, -5.0], [3.0, 5.0])
        grid_agent.observe(s, rng.uniform(-5.0, 5.0, 1), s + rng.normal(0, 0.1, 2))
    from torchgpvi import checkpoint

    ck = checkpoint.payload(grid_agent)
    ck["config"]["actions"] = {**ck["config"]["actions"], "selection": "gradient"}
    grad_agent = type(grid_agent).from_payload(ck)
    assert grad_agent.config.actions.gradient_steps == 3
    gains = []
    for s in rng.uniform([-3.0, -5.0], [3.0, 5.0], (12, 2)):
        st = torch.as_tensor(s).unsqueeze(0)
        q = []
        for agent in (grid_agent, grad_agent):
            a = torch.as_tensor(agent.act(s, explore=False)).reshape(1, 1)
            with torch.no_grad():
                q.append(float(grid_agent.q_function(st, a)[0][0]))
        assert q[1] >= q[0] - 1e-9
        gains.append(q[1] - q[0])
    assert max(gains) > 1e-3  # 5 grid points leave something to gain
