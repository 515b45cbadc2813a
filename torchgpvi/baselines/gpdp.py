"""The GPDP-style baseline of the paper's Fig. 1: value iteration on GP models fitted offline.

As the paper used it: ``n_states`` states sampled uniformly at random in the operating range, one
transition observed from each under a uniformly random action (resetting the environment to
arbitrary states: GPDP's advantage over an online learner), the GP models fitted offline, value
iteration to convergence on those states with the *same* backup as the online agent (eq. 8), and
the greedy policy evaluated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from torchgpvi.agent import OnlineValueIteration
from torchgpvi.gp.trainer import HyperparameterTrainer

__all__ = ["GPDPResult", "solve_gpdp"]


@dataclass
class GPDPResult:
    """The fitted agent (its greedy ``act(s, explore=False)`` is the GPDP policy) and the
    largest target change of the last sweep (convergence)."""

    agent: OnlineValueIteration
    sweeps: int
    last_change: float

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return self.agent.act(state, explore=False)


def solve_gpdp(
    env: gym.Env,
    make_agent: Callable[[np.ndarray], OnlineValueIteration],
    *,
    state_low: np.ndarray,
    state_high: np.ndarray,
    n_states: int = 400,
    seed: int = 0,
    max_sweeps: int = 300,
    tol: float = 1e-3,
    train_every: int = 25,
    dynamics_steps: int = 200,
) -> GPDPResult:
    """Fit GP^d on random transitions, then iterate the value backup on the sampled states.

    Args:
        env: an environment whose ``reset(options={"state": s})`` starts from ``s``.
        make_agent: ``make_agent(value_points)`` builds the agent holding the models; the sampled
            states (``n x d``) are its value support set.
        state_low, state_high: ``d`` bounds of the operating range.
        n_states: sampled states (the paper's GPDP used 400).
        seed: seeds the sampling and the random actions.
        max_sweeps: at most this many sweeps of value iteration.
        tol: stop when no target moves by more than ``tol`` times its scale in a sweep.
        train_every: re-fit GP^v's hyperparameters every this many sweeps (as online).
        dynamics_steps: Adam steps of the one offline GP^d fit.

    Returns:
        :class:`GPDPResult`.
    """
    rng = np.random.default_rng(seed)
    low, high = np.asarray(state_low, float), np.asarray(state_high, float)
    states = rng.uniform(low, high, size=(n_states, low.shape[0]))
    agent = make_agent(states)
    a_low = agent.action_low.cpu().numpy()
    a_high = agent.action_high.cpu().numpy()
    env.reset(seed=seed)
    for s0 in states:
        s, _ = env.reset(options={"state": s0})
        a = rng.uniform(a_low, a_high)
        s1, *_ = env.step(a)
        agent.dynamics.observe(np.concatenate([s, a]), agent.state_change(s, s1))
    HyperparameterTrainer(agent.dynamics, steps=dynamics_steps, lr=agent.config.hyper_lr).step()
    value_trainer = HyperparameterTrainer(
        agent.value, steps=agent.config.hyper_steps, lr=agent.config.hyper_lr
    )
    change = np.inf
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):
        before = agent.value.targets.clone()
        agent.sweep()
        diff = (agent.value.targets - before).abs().max()
        change = float(diff / before.abs().max().clamp_min(1.0))
        if sweeps % train_every == 0:
            value_trainer.step()
        elif change < tol:
            break
    return GPDPResult(agent, sweeps, change)
