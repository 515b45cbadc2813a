"""A Stable-Baselines3-shaped face of the agent: ``from_env``, ``learn``, ``predict``.

The functions here implement :meth:`~torchgpvi.OnlineValueIteration.from_env`,
:meth:`~torchgpvi.OnlineValueIteration.learn` and
:meth:`~torchgpvi.OnlineValueIteration.predict` on top of the paper's loop (``act`` /
``observe``); they take the agent as an argument and never import it::

    env = torchgpvi.wrappers.CosSinToAngle(gym.make("Pendulum-v1"))
    agent = OnlineValueIteration.from_env(env, QuadraticReward([1.0, 0.1], periodic=[0]))
    agent.learn(total_timesteps=2_000)                # the bound env (agent.get_env())
    action, _ = agent.predict(observation)            # d -> da;  n x d -> n x da
    agent.save("agent.pt"); agent = OnlineValueIteration.load("agent.pt", device="cpu")

``learn`` uses the agent's learner as it is: the in-process learner by default, so every
transition of a simulator is learned, however fast the env steps.

The observation of the env given to ``from_env`` / ``learn`` is the agent's state; adapt it with
the Gymnasium wrappers of :mod:`torchgpvi.wrappers`.

Defaults derived from the spaces (:func:`settings_from_spaces`), so that a new env works without
tuning; each is calibrated on the pendulum preset (:data:`torchgpvi.presets.PENDULUM`, whose
values ``docs/experiments.md`` measured) and overridden by any setting given:

* a bounded observation box ``[low, high]`` becomes ``state_low`` / ``state_high`` and GP^v is
  preloaded with ``value_points = 100 d`` states drawn in it (the pendulum: 200), at most
  ``capacity_value`` when that is given;
* every support set's distance criterion is per coordinate: its ``scales`` are the widths of the
  state box and the action box and ``nu = 0.032`` (:data:`NU_FRACTION`), so an input is new
  when it moved 3.2 % of the box in any combination of coordinates (the pendulum preset:
  ``0.2 = 0.032 x 2 pi`` in the angle), whatever each coordinate's units
  (``MountainCarContinuous-v0``'s position spans 1.8, its velocity 0.14: no wrapper needed);
  with an unbounded box the config defaults stay;
* GP^v's noise floor is ``(0.5 x (max r - min r))^2`` over the preloaded states (about four
  times the pendulum preset's standard deviation, whose floor of 30 is
  ``(0.12 x (max r - min r))^2``: :data:`VALUE_NOISE_FRACTION`); with no reward given, the
  agent learns the env's reward (:mod:`torchgpvi.learned_reward`: GP^r's support set derived
  as GP^d's) and the same
  fraction applies to the range of the rewards observed (``value_noise_fraction``);
* the periodic coordinates are the env's ``periodic`` attribute (set by
  :class:`~torchgpvi.wrappers.CosSinToAngle` and the package's envs), else the reward's;
* hyperparameter rounds as the data grows (``train_schedule="doubling"``,
  :data:`FROM_ENV_SCHEDULE`) unless any hyperparameter-round setting is given
  (``train_every=50`` then means a round every 50 transitions, as it says).
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from torchgpvi import _validation as V
from torchgpvi import settings as numerics
from torchgpvi.config import FLAT_KEYS, ValueConfig
from torchgpvi.errors import InputValidationError
from torchgpvi.logging import TensorBoardLogger
from torchgpvi.rewards import Reward
from torchgpvi.rollout import Step, rollout
from torchgpvi.utils import wrap_periodic
from torchgpvi.wrappers import env_attr

__all__ = [
    "Callback",
    "LearnStep",
    "check_env_fits",
    "env_settings",
    "learn",
    "predict",
    "settings_from_spaces",
]

NU_FRACTION = 0.032
"""``nu`` in units of the box widths, the per-coordinate distance scales (the pendulum preset:
0.2 / 2 pi)."""
VALUE_POINTS_PER_DIM = 100
"""Preloaded GP^v states per state dimension (the pendulum preset: 200 for d = 2)."""
VALUE_NOISE_FRACTION = 0.5
"""GP^v's noise standard deviation as a fraction of the reward's range over the state box (of
the rewards observed, for a learned reward: ``value_noise_fraction``). At 0.12 (the pendulum
preset's ratio) GP^v interpolated its bootstrapped targets (noise 1e-4 of the signal variance),
the backup was not a contraction and ``learn`` on Pendulum-v1 diverged on one of 3 seeds; 0.24
ended all 3 near the optimum (``benchmarks/learn_speed.py``, ``docs/data/
learn_speed_probes.json``). With the per-coordinate scales and the learned reward, 0.24 left a
hanging start of Pendulum-v1 (``reset(seed=4)``) held at full torque below the horizontal by
2 of 3 seeds after 2,000 steps (GP^v far too optimistic there); 0.5 swung it up
(``benchmarks/gym_curves.py``: ``docs/data/gym_noise_fraction_probe.json`` against
``docs/data/gym_curves_pendulum.json``)."""
FROM_ENV_SCHEDULE = "doubling"
"""``from_env``'s hyperparameter schedule (``train_schedule``): rounds at 10, 20, 40, 80, 160
transitions, then every 200 (:class:`~torchgpvi.config.TrainingConfig`). On Pendulum-v1 it
learns 2,000 steps in a fraction of the time of a round every 10 transitions, at the same
return (``benchmarks/learn_speed.py``, ``docs/data/learn_speed_issue25.json``)."""


@dataclass(frozen=True)
class LearnStep:
    """What a :meth:`~torchgpvi.OnlineValueIteration.learn` callback receives after each
    environment step.

    Attributes:
        num_timesteps: environment steps of this ``learn`` call so far (this one included).
        episode: 1-based episode index within this ``learn`` call.
        step: the transition (:class:`~torchgpvi.rollout.Step`: state, action, reward, ...).
        agent: the learning agent.
    """

    num_timesteps: int
    episode: int
    step: Step
    agent: Any


Callback = Callable[[LearnStep], "bool | None"]


class _Stop(Exception):
    """Raised inside the roll-out's step hook when the callback returns ``False``."""


def _flat_box(space: object, name: str) -> spaces.Box:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise InputValidationError(f"{name}: expected a flat gymnasium Box, got {space!r}")
    return space


def settings_from_spaces(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    reward: Reward | None,
    periodic: Sequence[int] | None = None,
) -> dict[str, Any]:
    """The settings :meth:`~torchgpvi.OnlineValueIteration.from_env` derives from the spaces
    (see the module docs).

    Args:
        observation_space: flat ``Box`` of ``d`` coordinates (the agent's state).
        action_space: flat ``Box`` of ``da`` finite bounds.
        reward: the reward of the state (``reward.dim == d``), or ``None`` (the agent learns
            the env's reward: GP^r's support set is derived as GP^d's, and GP^v's noise floor
            follows the rewards observed, ``value_noise_fraction``).
        periodic: indices of angle coordinates (``None``: the reward's; none without one).

    Returns:
        Keyword settings for :class:`~torchgpvi.config.AgentConfig.create` (``state_dim``,
        ``action_low``, ``action_high``, ``periodic``, and, for a bounded box, ``state_low``,
        ``state_high``, ``value_points``, ``nu_dynamics``, ``nu_value``, the per-coordinate
        ``dynamics_scales`` and ``value_scales`` (the box widths), and ``value_noise_floor``
        or, with a learned reward, ``value_noise_fraction``, ``nu_reward`` and
        ``reward_scales``).

    Raises:
        InputValidationError: naming the space or reward that does not fit.
    """
    obs = _flat_box(observation_space, "observation_space")
    act = _flat_box(action_space, "action_space")
    if not act.is_bounded("both"):
        raise InputValidationError("action_space: needs finite bounds on every action")
    d = obs.shape[0]
    if reward is not None and not isinstance(reward, Reward):
        raise InputValidationError(
            f"reward: expected a torchgpvi Reward or None (learn the env's reward), got "
            f"{type(reward).__name__}"
        )
    if reward is not None and reward.dim != d:
        raise InputValidationError(f"reward: dimension {reward.dim} != observation size {d}")
    if periodic is None:
        periodic = () if reward is None else reward.periodic
    periodic = tuple(periodic)
    a_low = np.asarray(act.low, dtype=np.float64)
    a_high = np.asarray(act.high, dtype=np.float64)
    out: dict[str, Any] = {
        "state_dim": d,
        "action_low": a_low.tolist(),
        "action_high": a_high.tolist(),
        "periodic": list(periodic),
    }
    low = np.asarray(obs.low, dtype=np.float64)
    high = np.asarray(obs.high, dtype=np.float64)
    for i in periodic:  # an angle's box is one period whatever the space says
        low[i], high[i] = -math.pi, math.pi
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return out
    widths = np.concatenate([high - low, a_high - a_low])  # d + da
    n = VALUE_POINTS_PER_DIM * d
    out.update(
        state_low=low.tolist(),
        state_high=high.tolist(),
        value_points=n,
        nu_dynamics=NU_FRACTION,
        nu_value=NU_FRACTION,
        dynamics_scales=widths.tolist(),
        value_scales=widths[:d].tolist(),
    )
    if reward is None:  # learned: its range is not known before the env pays it
        out.update(
            nu_reward=NU_FRACTION,
            reward_scales=widths.tolist(),
            value_noise_fraction=VALUE_NOISE_FRACTION,
        )
        return out
    states = np.random.default_rng(0).uniform(low, high, size=(n, d))
    with torch.no_grad():
        r = reward(torch.as_tensor(states, dtype=reward.weights.dtype)).double()
    spread = float(r.max() - r.min()) if n > 1 else 1.0
    out["value_noise_floor"] = max((VALUE_NOISE_FRACTION * spread) ** 2, 1e-6)
    return out


def _value_budget(settings: dict[str, Any]) -> int | None:
    """GP^v's budget as ``settings`` leave it (a flat key, a ``value`` section, or the
    default)."""
    if "capacity_value" in settings:
        return settings["capacity_value"]
    section = settings.get("value")
    if isinstance(section, ValueConfig):
        return section.budget
    if isinstance(section, dict) and "budget" in section:
        return section["budget"]
    return ValueConfig().budget


def env_settings(
    env: gym.Env, reward: Reward | None, settings: dict[str, Any]
) -> tuple[dict[str, Any], tuple[str, ...] | None]:
    """What ``from_env`` builds the agent from: the derived settings with ``settings`` on top,
    and the env's state names (``None``: it has none)."""
    periodic = env_attr(env, "periodic")
    derived = settings_from_spaces(
        env.observation_space,
        env.action_space,
        reward,
        None if periodic is None else tuple(periodic),
    )
    cap = _value_budget(settings)
    if cap is not None and "value_points" in derived and "value_points" not in settings:
        derived["value_points"] = min(derived["value_points"], int(cap))  # fits the budget
    training_keys = {k for k, (section, _) in FLAT_KEYS.items() if section == "training"}
    if "training" not in settings and not training_keys & set(settings):
        derived["train_schedule"] = FROM_ENV_SCHEDULE  # unless the rounds were set explicitly
    derived.update(settings)
    names = env_attr(env, "state_names")
    return derived, None if names is None else tuple(str(n) for n in names)


def check_env_fits(env: Any, state_dim: int, action_dim: int, name: str = "env") -> None:
    """Raise :class:`InputValidationError` naming ``name`` unless ``env`` has flat ``Box``
    spaces of ``state_dim`` observations and ``action_dim`` actions."""
    if not isinstance(env, gym.Env):
        raise InputValidationError(f"{name}: expected a gymnasium Env, got {type(env).__name__}")
    obs = _flat_box(env.observation_space, name)
    if obs.shape != (state_dim,):
        raise InputValidationError(
            f"{name}: observation shape {obs.shape} != the agent's state ({state_dim},)"
        )
    act = _flat_box(env.action_space, name)
    if act.shape != (action_dim,):
        raise InputValidationError(
            f"{name}: action shape {act.shape} != the agent's action ({action_dim},)"
        )


def _tensorboard_logger(agent: Any, tb_log_name: str, reset: bool) -> None:
    """A new TensorBoard run ``<tensorboard_log>/<tb_log_name>_<n>`` for this ``learn``, as
    SB3 does (``n``: one past the highest there; the same run continues when not ``reset``)."""
    root = getattr(agent, "tensorboard_log", None)
    if root is None or (not reset and getattr(agent, "tensorboard_run", None) is not None):
        return
    import os

    os.makedirs(root, exist_ok=True)
    taken = [
        int(d.rsplit("_", 1)[1])
        for d in os.listdir(root)
        if d.startswith(tb_log_name + "_") and d.rsplit("_", 1)[1].isdigit()
    ]
    path = os.path.join(root, f"{tb_log_name}_{max(taken, default=0) + 1}")
    if getattr(agent, "tensorboard_run", None) is not None:
        agent.logger.close()
    agent.logger = TensorBoardLogger(path)
    agent.tensorboard_run = path  # the run this learn logs to (public, as SB3 users read it)


def learn(
    agent: Any,
    total_timesteps: Any,
    *,
    callback: Callback | None = None,
    log_interval: int = 1,
    tb_log_name: str = "OnlineValueIteration",
    reset_num_timesteps: bool = True,
    progress_bar: bool = False,
    env: gym.Env | None = None,
    seed: int | None = None,
    options: Mapping[str, Any] | None = None,
) -> Any:
    """:meth:`~torchgpvi.OnlineValueIteration.learn` (see there).

    Episodes run through :func:`torchgpvi.rollout.rollout` with the agent as its learner
    (epsilon-greedy ``act``, ``observe`` on every transition); an episode ends when the env
    terminates or truncates, and the last one is cut at the step budget. With the process
    learner, ``learn`` returns once the learner has caught up (the progress bar shows it).
    """
    if isinstance(total_timesteps, gym.Env):  # the earlier form: learn(env, n)
        env, total_timesteps, callback = total_timesteps, callback, None
    total = V.check_int(total_timesteps, "total_timesteps", minimum=1)
    V.check_int(log_interval, "log_interval", minimum=1)
    env = agent.get_env() if env is None else env
    if env is None:
        raise InputValidationError(
            "env: none bound; build the agent with from_env(env, ...), call set_env(env), or "
            "pass env="
        )
    check_env_fits(env, agent.config.state_dim, agent.config.action_dim)
    if callback is not None and not callable(callback):
        raise InputValidationError("callback: expected a callable or None")
    if seed is None and not _seeded(agent, env):  # as SB3 seeds its env with the model's seed
        seed = agent.config.seed
    if reset_num_timesteps:
        agent.num_timesteps = 0
    _tensorboard_logger(agent, tb_log_name, reset_num_timesteps)
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="step")
    done, episode, returns = 0, 0, []
    t_start = time.perf_counter()

    def on_step(step: Step) -> None:
        nonlocal done
        done += 1
        agent.num_timesteps += 1
        if bar is not None:
            bar.update(1)
        if callback is not None and callback(LearnStep(done, episode, step, agent)) is False:
            raise _Stop

    try:
        with agent.compute_threads():  # the whole loop at the agent's threads (one switch)
            while done < total:
                episode += 1
                traj = rollout(
                    env,
                    agent.act,
                    learner=agent,
                    max_steps=total - done,
                    seed=seed if episode == 1 else None,
                    options=options,
                    on_step=on_step,
                )
                returns.append(traj.episode_return)
                if episode % log_interval == 0:
                    _log_episodes(agent, returns, len(traj), done, t_start)
    except _Stop:
        pass
    finally:
        if bar is not None:
            bar.close()
    _catch_up(agent, progress_bar)
    return agent


_SEEDED: weakref.WeakKeyDictionary[Any, weakref.WeakSet[Any]] = weakref.WeakKeyDictionary()
"""Agent -> the envs its ``learn`` has reset (with a seed) before."""


def _seeded(agent: Any, env: Any) -> bool:
    """Whether ``agent``'s ``learn`` has reset ``env`` before (its episodes then continue the
    env's own random stream); marks it as reset."""
    seen = _SEEDED.setdefault(agent, weakref.WeakSet())
    try:
        if env in seen:
            return True
        seen.add(env)
    except TypeError:  # an env that cannot be weakly referenced: every learn seeds it
        pass
    return False


def _log_episodes(agent: Any, returns: list[float], length: int, done: int, t0: float) -> None:
    lg = agent.logger
    lg.record("rollout/ep_rew_mean", float(np.mean(returns[-100:])))
    lg.record("rollout/ep_len", float(length))
    lg.record("time/fps", done / max(time.perf_counter() - t0, 1e-9))
    lg.record("time/total_timesteps", float(agent.num_timesteps))
    lg.dump(agent.num_timesteps)


def _catch_up(agent: Any, progress_bar: bool) -> None:
    """Return with the learner caught up; with a bar, the process learner's catch-up shown."""
    learner = agent.learner
    backlog = getattr(learner, "backlog", 0)
    if progress_bar and learner.background and backlog > 0:
        from tqdm.auto import tqdm

        with tqdm(total=backlog, unit="transition", desc="learner catching up") as bar:
            while not learner.caught_up() and learner.alive:
                bar.n = backlog - learner.backlog
                bar.refresh()
                time.sleep(0.1)
            bar.n = backlog
            bar.refresh()
    agent.wait_learning()


def predict(agent: Any, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
    """:meth:`~torchgpvi.OnlineValueIteration.predict` (see there): the argmax of
    ``Q(s, .)`` over the action grid for all observations at once (one ``n x p``
    evaluation); with ``deterministic=False`` each action is replaced, with probability
    ``epsilon``, by a uniform random one from the agent's generator.
    ``actions.selection="gradient"`` is not applied here (``act`` refines)."""
    cfg = agent.config
    kw = {"dtype": agent.dtype, "device": agent.device}
    x = V.as_tensor(observation, "observation", ndim=(1, 2), last_dim=cfg.state_dim, **kw)
    single = x.ndim == 1
    s = wrap_periodic(x.reshape(-1, cfg.state_dim), cfg.periodic)  # n x d
    with numerics.validate_inputs(False), torch.no_grad():  # checked at the boundary
        q, _ = agent.q_function(s.unsqueeze(1), agent.action_grid.unsqueeze(0))  # n x p
        a = agent.action_grid[q.argmax(dim=-1)]  # n x da
        if not deterministic and cfg.epsilon > 0:
            # drawn where the agent's generator lives (the CPU), then moved
            gkw = {"generator": agent.generator, "dtype": agent.dtype}
            gkw["device"] = agent.generator.device
            coin = torch.rand(s.shape[0], 1, **gkw).to(agent.device) < cfg.epsilon
            u = torch.rand(s.shape[0], cfg.action_dim, **gkw).to(agent.device)
            rand = agent.action_low + u * (agent.action_high - agent.action_low)
            a = torch.where(coin, rand, a)
    out = a.cpu().numpy()
    return (out[0] if single else out), None
