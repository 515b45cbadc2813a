"""A pendulum agent with support sets of chosen sizes, for timing (not a benchmark itself).

The dynamics support holds true pendulum transitions (eq. 10-11, no noise) from states and
torques drawn uniformly in the operating range; the value support holds uniform random states
with targets from the reward; the hyperparameters are fixed at values typical of a learned run
(so every size is timed with the same kernel widths), with a GP^v noise for which the backup is a
contraction (spectral radius 0.97 at the paper's sizes), so repeated sweeps stay bounded. Both
sets are capped at their size, so a step that adds a point evicts the oldest and the sizes stay
put. The discount and ``nu_value`` are pinned to the values the figures in
``docs/performance.md`` were measured with (0.99, 0.3), so later changes of the pendulum preset
do not move the benchmark.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.envs.pendulum import PendulumParams, pendulum_step
from torchgpvi.presets import pendulum_agent

DYNAMICS_HYPER = {
    "lengthscale": [[1.2, 4.0, 6.0], [1.0, 3.0, 4.0]],
    "outputscale": [0.05, 2.0],
    "noise": [1e-4, 1e-4],
}
VALUE_HYPER = {"lengthscale": [[1.0, 3.0]], "outputscale": [1e4], "noise": [100.0]}


def scenario_agent(
    n_value: int,
    n_dynamics: int,
    n_actions: int = 41,
    *,
    seed: int = 0,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    **overrides: object,
) -> tuple[OnlineValueIteration, np.ndarray]:
    """A pendulum agent with ``n_value`` value and ``n_dynamics`` dynamics support points.

    Both sets are capped at these sizes; hyperparameter rounds are off (``train_every`` huge).

    Returns:
        ``(agent, states)``: the agent and the ``n_dynamics x 2`` states of its dynamics data.
    """
    rng = np.random.default_rng(seed)
    settings: dict[str, object] = {
        "n_actions": n_actions,
        "value_points": n_value,
        "capacity_value": n_value,
        "capacity_dynamics": n_dynamics,
        "train_every": 10**9,
        "gamma": 0.99,
        "nu_value": 0.3,
    }
    settings.update(overrides)
    agent = pendulum_agent(seed, device=device, dtype=dtype, **settings)
    s = np.stack(
        [rng.uniform(-math.pi, math.pi, n_dynamics), rng.uniform(-6.0, 6.0, n_dynamics)], -1
    )
    a = rng.uniform(-5.0, 5.0, n_dynamics)
    st = torch.as_tensor(s, dtype=dtype, device=device)
    at = torch.as_tensor(a, dtype=dtype, device=device)
    s1 = pendulum_step(st, at, PendulumParams())
    agent.dynamics.add(torch.cat([st, at.unsqueeze(-1)], dim=-1), agent._change(st, s1))
    agent.dynamics.gp.set_hyperparameters(**DYNAMICS_HYPER)
    agent.value.gp.set_hyperparameters(**VALUE_HYPER)
    with torch.no_grad():
        v = agent.reward(agent.value.inputs) / (1 - agent.config.gamma)
    agent.value.set_targets(v)
    agent.sweep()  # factors warm
    return agent, s
