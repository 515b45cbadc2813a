"""Every figure of the package (matplotlib is optional: ``pip install torchgpvi[plot]``).

Every function returns a matplotlib ``Figure``; :func:`available` tells whether matplotlib is
installed, so callers can skip figures without it.

* the agent: :func:`value_and_policy_figure`, :func:`trajectory_figure` (TensorBoard images);
* the pendulum experiments: :func:`learning_curve_figure` (Fig. 1), :func:`angle_figure`
  (Fig. 2);
* the blimp experiments: :func:`fig3_figure` (learning online), :func:`fig4_figure` (the mass
  change);
* Gymnasium's own envs: :func:`gym_curves_figure` (return over environment steps, with the
  published model-free figures).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torchgpvi.evaluation import PENDULUM_OPTIMUM

if TYPE_CHECKING:  # pragma: no cover
    from torchgpvi.agent import OnlineValueIteration
    from torchgpvi.baselines.gpdp import GPDPSummary
    from torchgpvi.experiments.blimp import AdaptationResult, OnlineLearningResult
    from torchgpvi.experiments.pendulum import AngleTraces, CurveSummary

__all__ = [
    "available",
    "value_and_policy_figure",
    "trajectory_figure",
    "learning_curve_figure",
    "angle_figure",
    "fig3_figure",
    "fig4_figure",
    "gym_curves_figure",
]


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
    action_label: str = "greedy torque (N m)",
) -> Any:
    """Two panels over a 2-D state space: the GP^v mean with its support states, and the greedy
    (grid-argmax) policy with the GP^d support projected onto the state plane.

    Args:
        agent: an agent with a 2-D state and a 1-D action.
        bounds: ``((x0, x1), (y0, y1))`` of the plotted state box.
        resolution: grid points per axis.
        labels: the two state axes' labels, with units.
        action_label: the policy colour bar's label, with the action's unit (the pendulum's
            torque by default).

    Returns:
        the matplotlib figure; a legend names the markers (GP^v support states, GP^d support
        inputs).
    """
    plt = _plt()
    (x0, x1), (y0, y1) = bounds
    xs = np.linspace(x0, x1, resolution)
    ys = np.linspace(y0, y1, resolution)
    X, Y = np.meshgrid(xs, ys)
    S = torch.as_tensor(
        np.stack([X.ravel(), Y.ravel()], -1), dtype=agent.dtype, device=agent.device
    )
    with torch.no_grad():
        V = agent.q_function.value_at(S).cpu().numpy().reshape(X.shape)
        q, _ = agent.q_function(S.unsqueeze(1), agent.action_grid.unsqueeze(0))
        A = agent.action_grid[q.argmax(dim=1), 0].cpu().numpy().reshape(X.shape)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    im = axes[0].pcolormesh(X, Y, V, shading="auto", cmap="viridis")
    fig.colorbar(im, ax=axes[0], label="V(s)")
    sv = agent.value.inputs.cpu().numpy()
    if len(sv):
        axes[0].scatter(
            sv[:, 0],
            sv[:, 1],
            s=6,
            c="white",
            edgecolors="k",
            linewidths=0.3,
            label="GP^v support state",
        )
        axes[0].legend(loc="upper right", fontsize=7, framealpha=0.8)
    axes[0].set_title(f"value function, |D^v| = {len(sv)}")
    im = axes[1].pcolormesh(X, Y, A, shading="auto", cmap="coolwarm")
    fig.colorbar(im, ax=axes[1], label=action_label)
    sd = agent.dynamics.inputs.cpu().numpy()
    if len(sd):
        axes[1].scatter(
            sd[:, 0],
            sd[:, 1],
            s=6,
            c="k",
            marker="x",
            linewidths=0.5,
            label="GP^d support input (s, a) at its state",
        )
        axes[1].legend(loc="upper right", fontsize=7, framealpha=0.8)
    axes[1].set_title(f"greedy policy, |D^d| = {len(sd)}")
    for ax in axes:
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    return fig


def trajectory_figure(
    states: np.ndarray,
    dt: float = 0.1,
    title: str = "evaluation run",
    labels: tuple[str, ...] = ("phi (rad)", "phi_dot (rad/s)"),
    periodic: tuple[int, ...] = (0,),
    ylabel: str = "state (rad, rad/s)",
) -> Any:
    """The coordinates of a ``T x d`` trajectory over time.

    Args:
        states: ``T x d`` states.
        dt: the control period (s).
        title: the figure's title.
        labels: one legend entry per coordinate, with units.
        periodic: angle coordinates, drawn unwrapped (continuous, no vertical line where the
            angle wraps at ``+-pi``).
        ylabel: the y axis's label.
    """
    plt = _plt()
    states = np.asarray(states, dtype=np.float64).copy()
    for j in periodic:
        if j < states.shape[1]:
            states[:, j] = _continuous(states[:, j])
    t = np.arange(len(states)) * dt
    fig, ax = plt.subplots(figsize=(6, 3), constrained_layout=True)
    for j in range(states.shape[1]):
        ax.plot(t, states[:, j], label=labels[j] if j < len(labels) else f"s{j}")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.legend(loc="upper right")
    ax.set_title(title)
    return fig


# ------------------------------------------------------------------ pendulum, Fig. 1 and 2
def learning_curve_figure(
    summaries: Sequence[CurveSummary],
    *,
    optimum: float = PENDULUM_OPTIMUM,
    gpdp: GPDPSummary | None = None,
    log_y: bool = False,
) -> Any:
    """Fig. 1: the median evaluation error per episode with its quartiles (a bar per episode,
    the settings side by side), the DP optimum and the GPDP median with its quartile range
    (a shaded band), every one in the legend. Linear axes by default: on a log axis the range
    that matters (the optimum to 2x it) is a sliver; the right axis reads the error as a
    multiple of the optimum.

    Returns:
        A matplotlib ``Figure`` (needs matplotlib).
    """
    plt = _plt()
    fig, (ax, zoom) = plt.subplots(
        2,
        1,
        figsize=(7.5, 6.5),
        sharex=True,
        constrained_layout=True,
        gridspec_kw={"height_ratios": [1.5, 1]},
    )
    n_set = max(1, len(summaries))
    width = 0.5 / n_set
    for axis in (ax, zoom):
        for i, s in enumerate(summaries):
            x = np.asarray(s.episodes, float) + (i - (n_set - 1) / 2) * width
            med = np.asarray(s.median, float)
            err = np.stack([med - np.asarray(s.q25, float), np.asarray(s.q75, float) - med])
            axis.errorbar(
                x,
                med,
                yerr=err,
                marker="o",
                ms=4,
                lw=1.4,
                elinewidth=0.9,
                capsize=2,
                color=f"C{i}",
                label=f"{s.setting}: median, bar = quartiles",
            )
        axis.axhline(optimum, color="k", ls="--", lw=1, label=f"DP optimum ({optimum:.1f})")
        if gpdp is not None:
            axis.axhspan(
                gpdp.q25,
                gpdp.q75,
                color="tab:red",
                alpha=0.12,
                lw=0,
                label=f"GPDP quartiles ({gpdp.q25:.1f}-{gpdp.q75:.1f})",
            )
            axis.axhline(
                gpdp.median,
                color="tab:red",
                lw=1.2,
                label=f"GPDP median ({gpdp.median:.1f}), {len(gpdp.runs)} seeds",
            )
        right = axis.secondary_yaxis(
            "right", functions=(lambda y: y / optimum, lambda r: r * optimum)
        )
        right.set_ylabel("x the DP optimum")
        axis.set_ylabel("evaluation error (rad^2)")
    if log_y:
        ax.set_yscale("log")
    else:
        top = max([float(np.max(s.q75)) for s in summaries] + [optimum * 1.2])
        ax.set_ylim(optimum * 0.9, top * 1.05)
    ax.set_ylabel("evaluation error  sum phi^2 over 50 steps (rad^2)")
    zoom.set_ylim(optimum * 0.98, optimum * 1.4)
    zoom.set_title("the same, 1.0-1.4 x the optimum", fontsize=9)
    zoom.set_xlabel("episode (5 s of learning each)")
    zoom.xaxis.get_major_locator().set_params(integer=True)
    n = summaries[0].n_seeds if summaries else 0
    ax.set_title(f"pendulum swing-up: online value iteration, {n} seeds per setting")
    ax.legend(fontsize=8, loc="upper right")
    return fig


def _continuous(phi: np.ndarray) -> np.ndarray:
    """The angle unwrapped (no jumps of 2 pi), shifted by a multiple of 2 pi so that its last
    sample lies in ``[-pi, pi)``: a run that ends upright ends near 0 and starts at ``-pi`` or
    ``+pi`` (hanging) depending on the side it swung up on."""
    u = np.unwrap(np.asarray(phi, dtype=float))
    return u - 2 * np.pi * np.round(u[-1] / (2 * np.pi))


def angle_figure(traces: AngleTraces) -> Any:
    """Fig. 2: the angle over time in the evaluation runs after each episode, and the DP optimum.

    For display the angle is unwrapped (see :func:`_continuous`): 0 is upright, ``+-pi`` (and
    ``+-3 pi``) hanging down, so that a swing-up is one continuous curve that ends near 0. The
    CSV of :func:`~torchgpvi.experiments.pendulum.write_angle_csv` holds the wrapped angle the
    error squares.

    Returns:
        A matplotlib ``Figure`` (needs matplotlib).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    n = traces.phi.shape[0]
    for e in range(n):
        ax.plot(
            traces.time,
            _continuous(traces.phi[e]),
            color=cmap(e / max(n - 1, 1)),
            lw=1.2,
            label=f"after episode {e + 1} ({traces.errors[e]:.0f})",
        )
    if traces.optimal_phi is not None:
        ax.plot(traces.time, _continuous(traces.optimal_phi), "k--", lw=1.5, label="DP optimum")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ticks = np.arange(-2, 3) * math.pi
    ax.set_yticks(ticks, ["-2 pi", "-pi", "0", "pi", "2 pi"])
    for y in (-math.pi, math.pi):
        ax.axhline(y, color="k", lw=0.5, ls=":")
    ax.set_ylabel("phi (rad, unwrapped; +-pi = hanging down)")
    ax.set_title(f"evaluation runs during learning ({traces.setting}, seed {traces.seed})")
    ax.legend(fontsize=7, ncol=2, loc="best")
    return fig


# --------------------------------------------------------------------- blimp, Fig. 3 and 4
def fig3_figure(result: OnlineLearningResult) -> Any:
    """Fig. 3 (matplotlib ``Figure``): altitude of the learning run and of the DP baseline, and
    the error ``|h - h_DP|`` to the baseline."""
    plt = _plt()
    f, b = result.flight, result.baseline
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True, constrained_layout=True)
    ax0.plot(f.time, f.altitude, label="learning online")
    ax0.plot(b.time, b.altitude, "--", lw=1, label="DP baseline")
    ax0.axhline(f.goal_altitude, color="k", lw=0.5)
    ax0.set_ylabel("altitude (m)")
    ax0.legend(loc="lower right")
    ax0.set_title(
        f"learning from scratch: steady-state error {result.steady_state_error_m:.3f} m, "
        f"|D^d| = {result.n_dynamics}, |D^v| = {result.n_value}",
        fontsize=9,
    )
    ax1.plot(f.time, np.abs(f.altitude - b.altitude), color="C3")
    ax1.set_ylabel("|h - h_DP| (m)")
    ax1.set_xlabel("time (s)")
    return fig


def fig4_figure(result: AdaptationResult, *, smooth_s: float = 2.0) -> Any:
    """Fig. 4 (matplotlib ``Figure``): altitude and thrust of each flight through the change;
    the thrust, which chatters between commands from step to step, as a ``smooth_s``-second
    moving average in the flight's colour."""
    plt = _plt()
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True, constrained_layout=True)
    labels = {
        "projection": "re-learning with eq. 9",
        "no_projection": "re-learning without eq. 9",
        "frozen": "no learning",
        "fixed_hyperparameters": "eq. 9, hyperparameters kept",
    }
    styles = {
        "projection": "-",
        "no_projection": "--",
        "frozen": ":",
        "fixed_hyperparameters": "-.",
    }
    for name, f in result.flights.items():
        style, label = styles.get(name, "-"), labels.get(name, name)
        (line,) = ax0.plot(f.time, f.altitude, style, lw=1.2, label=label)
        ax1.plot(
            f.time,
            _moving_average(f.time, f.actions, smooth_s),
            style,
            lw=1.1,
            color=line.get_color(),
            label=label,
        )
        goal = f.goal_altitude
    ax0.axhline(goal, color="k", lw=0.5)
    for ax in (ax0, ax1):
        ax.axvline(result.change_time_s, color="gray", lw=0.8)
    ax0.set_ylabel("altitude (m)")
    ax0.legend(loc="lower left", fontsize=8)
    ax0.set_title(
        f"+{1e3 * result.mass_change_kg:.0f} g at {result.change_time_s:.0f} s", fontsize=9
    )
    ax1.set_ylabel(f"thrust command\n({smooth_s:g} s moving average)")
    ax1.set_xlabel("time (s)")
    return fig


def _moving_average(t: np.ndarray, u: np.ndarray, window_s: float) -> np.ndarray:
    """``u`` (per step) averaged over the last ``window_s`` seconds of ``t`` (uniform steps)."""
    t, u = np.asarray(t, float), np.asarray(u, float).reshape(len(t), -1)[:, 0]
    if len(t) < 2 or window_s <= 0:
        return u
    k = max(1, int(round(window_s / float(np.median(np.diff(t))))))
    c = np.cumsum(np.concatenate([[0.0], u]))
    n = np.arange(1, len(u) + 1)
    lo = np.maximum(0, n - k)
    return (c[n] - c[lo]) / (n - lo)


# ------------------------------------------------------------------ Gymnasium's own envs
def _interp_line(x: Any, xp: Any, fp: Any) -> Any:
    """``numpy.interp`` continued linearly past both ends (an axis's margins map one to one)."""
    xp, fp = np.asarray(xp, dtype=float), np.asarray(fp, dtype=float)
    x = np.asarray(x, dtype=float)
    out = np.interp(x, xp, fp)
    lo = (fp[1] - fp[0]) / (xp[1] - xp[0]) if xp[1] != xp[0] else 0.0
    hi = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2]) if xp[-1] != xp[-2] else 0.0
    out = np.where(x < xp[0], fp[0] + lo * (x - xp[0]), out)
    return np.where(x > xp[-1], fp[-1] + hi * (x - xp[-1]), out)


def gym_curves_figure(results: dict[str, Any], reference: dict[str, Any]) -> Any:
    """One panel per env: the greedy return over environment steps (mean over seeds and
    evaluation episodes with a ± std band, each seed's mean thin; a closed-form-reward variant
    of the same env in the same panel), the learning wall time on a top axis, and the
    published RL Zoo returns as horizontal lines.

    Args:
        results: ``{"tasks": {name: ...}}`` of ``benchmarks/gym_curves.py``.
        reference: ``docs/data/gym_reference.json`` (cited figures).
    """
    from torchgpvi.experiments.gym_curves import pooled
    from torchgpvi.statistics import curve_arrays

    plt = _plt()
    envs: dict[str, list[str]] = {}
    for name, task in results["tasks"].items():
        envs.setdefault(task["env_id"], []).append(name)
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.2), squeeze=False)
    for ax, (env_id, names) in zip(axes[0], envs.items()):
        for k, name in enumerate(names):
            task = results["tasks"][name]
            steps, returns, seeds = curve_arrays(task)
            _, mean, std, n = pooled(task)
            color = "tab:blue" if k == 0 else "tab:gray"
            for row in returns:
                ax.plot(steps, row, color=color, lw=0.5, alpha=0.4)
            wall = np.mean([task["seeds"][str(s)]["wall_s"] for s in seeds])
            ax.plot(
                steps,
                mean,
                color=color,
                marker="o",
                ms=3,
                label=f"{name}: {len(seeds)} seeds x {n // len(seeds)} starts, "
                f"{wall:.0f} s to {int(steps[-1])} steps",
            )
            ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.15, lw=0)
        for i, r in enumerate(reference["tasks"].get(env_id, [])):
            ax.axhline(
                r["mean_reward"],
                color=f"C{i + 1}",
                ls="--",
                lw=0.8,
                label=f"{r['algo']} (RL Zoo, after {r['n_timesteps']} steps)",
            )
        first = results["tasks"][names[0]]
        steps, _, seeds = curve_arrays(first)
        learn = np.mean([first["seeds"][str(s)]["learn_s"] for s in seeds], axis=0)
        top = ax.secondary_xaxis(
            "top",
            functions=(
                lambda x, st=steps, ls=learn: _interp_line(x, st, ls),
                lambda t, st=steps, ls=learn: _interp_line(t, ls, st),
            ),
        )
        top.set_xlabel("learning wall time (s, mean over seeds)")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("greedy episode return (env reward)")
        ax.set_title(env_id)
        ax.legend(fontsize=6.5, loc="lower right")
    fig.tight_layout()
    return fig
