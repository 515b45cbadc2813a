"""The agent's Stable-Baselines3 shape: ``from_env``, ``learn``, ``predict``, ``get_env``,
``set_env``.

:class:`SB3Shape` is a base of :class:`~torchgpvi.OnlineValueIteration`; each method is a thin
door to :mod:`torchgpvi.sb3`, where the loops and the space-derived defaults live, with SB3's
signatures and SB3's semantics (``learn`` returns the agent, ``predict`` returns
``(actions, None)``, ``tensorboard_log`` runs are numbered as SB3 numbers them).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from torchgpvi import sb3
from torchgpvi.logging import Logger
from torchgpvi.rewards import Reward

__all__ = ["SB3Shape"]


class SB3Shape:
    """Stable-Baselines3's methods for an agent (see the module docs)."""

    config: Any
    env: Any
    compute_threads: Any

    @classmethod
    def from_env(
        cls,
        env: Any,
        reward: Reward | None = None,
        *,
        seed: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        logger: Logger | None = None,
        tensorboard_log: str | os.PathLike[str] | None = None,
        **settings: Any,
    ) -> Any:
        """An agent for ``env``, bound to it (``agent.env``): sizes, bounds and defaults from
        its ``Box`` spaces (:func:`torchgpvi.sb3.settings_from_spaces`).

        Args:
            env: a Gymnasium env with flat ``Box`` spaces; its observation is the state (``d``).
            reward: the reward of the state (``d``), e.g. a
                :class:`~torchgpvi.rewards.QuadraticReward` towards the goal, the exact
                path; default ``None``: learn the env's own reward from each step's ``r``
                (:mod:`torchgpvi.learned_reward`).
            seed: seeds the agent's generator and the preloaded value states.
            device, dtype, logger: see :class:`OnlineValueIteration`.
            tensorboard_log: a folder: each :meth:`learn` logs to a new TensorBoard run in it
                (``<tb_log_name>_<n>``), as in Stable-Baselines3.
            **settings: any agent setting (flat, e.g. ``nu_dynamics=0.1``; or sections); each
                overrides the derived one.

        Raises:
            InputValidationError: naming the space, reward or setting that does not fit.
        """
        derived, names = sb3.env_settings(env, reward, settings)
        agent = cls(reward, seed=seed, device=device, dtype=dtype, logger=logger, **derived)
        if names is not None and len(names) == agent.config.state_dim:
            agent.state_names = names
        agent.tensorboard_log = tensorboard_log
        agent.set_env(env)
        return agent

    def get_env(self) -> Any:
        """The env :meth:`from_env` or :meth:`set_env` bound (``None``: none)."""
        return self.env

    def set_env(self, env: Any) -> None:
        """Bind ``env`` (its observation must be the agent's state): :meth:`learn`'s default.

        Raises:
            InputValidationError: naming ``env`` if its spaces do not fit the agent.
        """
        sb3.check_env_fits(env, self.config.state_dim, self.config.action_dim)
        self.env = env

    def learn(
        self,
        total_timesteps: int | Any,
        callback: sb3.Callback | None = None,
        log_interval: int = 1,
        tb_log_name: str = "OnlineValueIteration",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        *,
        env: Any = None,
        seed: int | None = None,
        options: Any = None,
        **legacy: Any,
    ) -> Any:
        """Algorithm 1 online for ``total_timesteps`` environment steps of the bound env
        (:func:`torchgpvi.sb3.learn`; Stable-Baselines3's signature; ``learn(env, n)``, the
        earlier form, still works).

        Args:
            total_timesteps: environment steps (>= 1).
            callback: called after every step with a :class:`~torchgpvi.sb3.LearnStep`;
                returning ``False`` stops learning at once.
            log_interval: episodes between logger dumps of ``rollout/ep_rew_mean``,
                ``time/fps`` and ``time/total_timesteps``.
            tb_log_name: the TensorBoard run's name in ``tensorboard_log`` (if set).
            reset_num_timesteps: start :attr:`num_timesteps` from 0 (else continue it).
            progress_bar: a tqdm bar over the steps, and over the learner's catch-up after
                them with the process learner.
            env: the env (default: the bound one, :meth:`get_env`).
            seed: seeds the env's first reset (default: the agent's ``seed`` the first time
                this agent learns on this env, as SB3 seeds its env with the model's seed;
                later calls continue the env's random stream); options: passed to every
                ``env.reset``.

        Returns:
            the agent itself (``agent.learn(...).save(...)`` chains, as in SB3).

        Raises:
            InputValidationError: naming ``total_timesteps``, ``env`` or ``callback`` before
                any step.
        """
        return sb3.learn(
            self,
            total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
            env=env,
            seed=seed,
            options=options,
            **legacy,
        )

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for observations, vectorised: ``d -> da`` or ``n x d -> n x da``
        (:func:`torchgpvi.sb3.predict`). Greedy by default: unlike SB3's stochastic policies,
        the agent's only randomness is exploration, which an evaluation should not see.

        Args:
            observation: ``d`` or ``n x d`` states (numpy, torch or nested lists).
            state, episode_start: ignored (SB3's recurrent-policy arguments).
            deterministic: greedy actions (``True``) or epsilon-greedy ones.

        Returns:
            ``(actions, None)``: ``da`` or ``n x da`` numpy actions in the bounds.

        Raises:
            InputValidationError: naming ``observation`` (shape, non-finite values).
        """
        with self.compute_threads():
            return sb3.predict(self, observation, deterministic)
