"""Shared helpers for torchgpvi's tests and for users testing code built on it (BoTorch-style).

* :data:`DTYPES` and :func:`devices` are what the suites are parametrized over: float32 and
  float64, the CPU and, where one is present, CUDA.
* :func:`tolerances` gives the ``rtol, atol`` a comparison at a dtype can expect.
* :func:`seeded` makes the seeded generator every test draws its numbers from.
* :func:`random_gp` and :func:`naive_posterior`: random GPs and a reference posterior by dense
  algebra (GPyTorch's kernel matrix and ``torch.linalg.solve``, independent of the cached
  factors and closed forms under test).
* :func:`scenario_agent`: a pendulum agent with given support-set sizes, no learning needed.

Nothing here seeds global state; nothing is imported by the library itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torchgpvi.gp.exact import GaussianProcess

__all__ = [
    "DTYPES",
    "agent_state",
    "assert_same_state",
    "naive_posterior",
    "random_gp",
    "DYNAMICS_HYPER",
    "VALUE_HYPER",
    "Tolerance",
    "devices",
    "scenario_agent",
    "seeded",
    "tolerances",
]

DTYPES: tuple[torch.dtype, ...] = (torch.float32, torch.float64)
"""The floating dtypes every GP, moment, reward and agent test runs in."""


def devices() -> list[str]:
    """``["cpu"]``, plus ``"cuda"`` when a CUDA device is available."""
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@dataclass(frozen=True)
class Tolerance:
    """Relative and absolute tolerances for ``torch.testing.assert_close``-style checks."""

    rtol: float
    atol: float

    def as_kwargs(self) -> dict[str, float]:
        return {"rtol": self.rtol, "atol": self.atol}


def tolerances(dtype: torch.dtype, *, loose: bool = False) -> Tolerance:
    """Tolerances for results computed in ``dtype``.

    Args:
        dtype: ``torch.float32`` or ``torch.float64``.
        loose: for results behind a Cholesky solve or a long reduction (float32 loses about
            ``cond(K) * 6e-8`` there).
    """
    if dtype == torch.float64:
        return Tolerance(1e-8, 1e-10) if not loose else Tolerance(1e-6, 1e-8)
    if dtype == torch.float32:
        return Tolerance(1e-4, 1e-5) if not loose else Tolerance(2e-3, 1e-3)
    raise ValueError(f"dtype: expected float32 or float64, got {dtype}")


def seeded(seed: int = 1234, device: str | torch.device = "cpu") -> torch.Generator:
    """A generator on ``device`` seeded with ``seed``."""
    return torch.Generator(device=device).manual_seed(seed)


# ------------------------------------------------------------------------ GPs
def naive_posterior(gp: GaussianProcess, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior mean and latent variance at ``q x d`` queries, ``q x k`` each, by dense algebra."""
    X, Y = gp.inputs, gp.targets.transpose(0, 1)  # n x d, k x n
    k = gp.num_outputs
    with torch.no_grad():
        kern = gp.kernel
        Kxx = kern(X.expand(k, *X.shape), X.expand(k, *X.shape)).to_dense()
        noise = gp.likelihood.noise.reshape(k, 1, 1)
        A = Kxx + noise * torch.eye(X.shape[0], dtype=X.dtype, device=X.device)
        Ks = kern(x.expand(k, *x.shape), X.expand(k, *X.shape)).to_dense()  # k x q x n
        kss = kern(x.expand(k, *x.shape), x.expand(k, *x.shape), diag=True)  # k x q
        sol = torch.linalg.solve(A, Ks.transpose(-1, -2))  # k x n x q
        mean = (Ks @ torch.linalg.solve(A, Y.unsqueeze(-1))).squeeze(-1)
        var = kss - (Ks.transpose(-1, -2) * sol).sum(-2)
    return mean.T, var.T


def random_gp(
    gen: torch.Generator,
    d: int,
    k: int,
    n: int,
    periodic: Sequence[int] = (),
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> GaussianProcess:
    """A GP on ``n`` random points in ``[-2, 2]^d`` (angles in ``[-pi, pi)``) with random
    targets ``n x k`` and random hyperparameters (drawn on the CPU from ``gen``)."""
    X = torch.rand(n, d, generator=gen, dtype=dtype) * 4 - 2
    if periodic:
        X[:, list(periodic)] = (
            torch.rand(n, len(periodic), generator=gen, dtype=dtype) * 2 * math.pi - math.pi
        )
    Y = torch.randn(n, k, generator=gen, dtype=dtype)
    gp = GaussianProcess(X.to(device), Y.to(device), periodic=periodic)
    ell = 0.3 + 1.5 * torch.rand(k, d, generator=gen, dtype=dtype)
    for p in periodic:
        ell[:, p] = ell[:, p].clamp_max(1.5)
    gp.set_hyperparameters(
        lengthscale=ell.to(device),
        outputscale=(0.2 + 2 * torch.rand(k, generator=gen, dtype=dtype)).to(device),
        noise=(1e-3 + 0.1 * torch.rand(k, generator=gen, dtype=dtype)).to(device),
    )
    return gp


# ------------------------------------------------------------------ scenario agents
DYNAMICS_HYPER = {
    "lengthscale": [[1.2, 4.0, 6.0], [1.0, 3.0, 4.0]],
    "outputscale": [0.05, 2.0],
    "noise": [1e-4, 1e-4],
}
"""GP^d hyperparameters of :func:`scenario_agent` (fitted to pendulum data once)."""

VALUE_HYPER = {"lengthscale": [[1.0, 3.0]], "outputscale": [1e4], "noise": [100.0]}
"""GP^v hyperparameters of :func:`scenario_agent` (a contracting backup)."""


def scenario_agent(
    n_value: int,
    n_dynamics: int,
    n_actions: int = 41,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
    **overrides: object,
):
    """A pendulum agent with ``n_value`` value and ``n_dynamics`` dynamics support points, for
    tests and benchmarks that need given sizes without learning first.

    Both sets are capped at these sizes; hyperparameter rounds are off (``train_every`` huge);
    GP^d holds ``n_dynamics`` true pendulum transitions from uniform states and actions, with
    :data:`DYNAMICS_HYPER`; GP^v has :data:`VALUE_HYPER` and targets ``r(s) / (1 - gamma)``.

    Returns:
        (tuple[OnlineValueIteration, numpy.ndarray]): ``(agent, states)``, the agent and the
            ``n_dynamics x 2`` states of its dynamics data.
    """
    import numpy as np

    from torchgpvi.config import uniform_states
    from torchgpvi.envs.pendulum import PendulumParams, pendulum_step
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.utils import wrap_periodic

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
    agent = pendulum_agent(seed, background=False, device=device, dtype=dtype, **settings)
    s = uniform_states(n_dynamics, (-math.pi, -6.0), (math.pi, 6.0), rng)
    a = rng.uniform(-5.0, 5.0, n_dynamics)
    st = torch.as_tensor(s, dtype=dtype, device=device)
    at = torch.as_tensor(a, dtype=dtype, device=device)
    s1 = pendulum_step(st, at, PendulumParams())
    delta = wrap_periodic(s1 - st, agent.config.periodic)  # what agent.state_change gives
    agent.dynamics.add(torch.cat([st, at.unsqueeze(-1)], dim=-1), delta)
    agent.dynamics.set_hyperparameters(**DYNAMICS_HYPER)
    agent.value.set_hyperparameters(**VALUE_HYPER)
    with torch.no_grad():
        v = agent.reward(agent.value.inputs) / (1 - agent.config.gamma)
    agent.value.set_targets(v.unsqueeze(-1))
    agent.sweep()  # factors warm
    return agent, s


# ------------------------------------------------------------------ agent state
def agent_state(agent) -> tuple:
    """Copies of everything an agent's behaviour depends on: support inputs and targets of both
    GPs, every tensor of its ``state_dict``, its generator's state and its step counter."""
    return (
        agent.dynamics.inputs.clone(),
        agent.dynamics.targets.clone(),
        agent.value.inputs.clone(),
        agent.value.targets.clone(),
        {k: v.clone() for k, v in agent.state_dict().items() if isinstance(v, torch.Tensor)},
        agent.generator.get_state().clone(),
        agent.num_steps,
    )


def assert_same_state(a: tuple, b: tuple) -> None:
    """Assert two :func:`agent_state` results are equal bit for bit."""
    for x, y in zip(a[:4], b[:4]):
        assert torch.equal(x, y)
    assert a[4].keys() == b[4].keys() and all(torch.equal(a[4][k], b[4][k]) for k in a[4])
    assert torch.equal(a[5], b[5]) and a[6] == b[6]
