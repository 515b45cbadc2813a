"""The agent's TensorBoard figures: units, legends, y labels, unwrapped angles."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from torchgpvi import plots  # noqa: E402
from torchgpvi.presets import pendulum_agent  # noqa: E402


def test_value_and_policy_figure_has_torque_units_and_a_legend():
    agent = pendulum_agent(0, value_points=15, background=False)
    agent.observe(np.array([-3.0, 0.0]), np.array([1.0]), np.array([-2.9, 0.5]))
    fig = plots.value_and_policy_figure(agent, resolution=11)
    ax_v, ax_p = fig.axes[:2]
    labels = [t.get_text() for ax in (ax_v, ax_p) for t in ax.get_legend().get_texts()]
    assert labels == ["GP^v support state", "GP^d support input (s, a) at its state"]
    colorbar_labels = [ax.get_ylabel() for ax in fig.axes[2:]]
    assert "greedy torque (N m)" in colorbar_labels
    assert ax_p.get_xlabel() == "phi (rad)" and ax_p.get_ylabel() == "phi_dot (rad/s)"
    plt.close(fig)


def test_trajectory_figure_unwraps_the_angle_and_labels_the_y_axis():
    t = np.arange(40)
    phi = np.remainder(-math.pi + 0.3 * t + math.pi, 2 * math.pi) - math.pi  # wraps once
    states = np.stack([phi, np.full(40, 3.0)], -1)
    fig = plots.trajectory_figure(states)
    ax = fig.axes[0]
    y = ax.get_lines()[0].get_ydata()
    assert np.abs(np.diff(y)).max() == pytest.approx(0.3)  # no 2 pi jump: no vertical line
    assert -math.pi <= y[-1] < math.pi  # ends where the wrapped angle does
    assert ax.get_ylabel() == "state (rad, rad/s)"
    np.testing.assert_array_equal(ax.get_lines()[1].get_ydata(), states[:, 1])
    plt.close(fig)
