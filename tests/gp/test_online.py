"""OnlineGP: distance criterion, capacity, eq. 9 projection, incremental factors."""

from __future__ import annotations

import math

import pytest
import torch

from torchgpvi.errors import NumericalError
from torchgpvi.gp import Change, OnlineGP
from torchgpvi.testing import DTYPES, devices, naive_posterior, tolerances


def stream(gen, n, f, low=-3.0, high=3.0, noise=0.01):
    for _ in range(n):
        x = torch.rand(1, generator=gen, dtype=torch.float64) * (high - low) + low
        yield x, f(x[0]) + noise * torch.randn((), generator=gen, dtype=torch.float64)


def fitted_sine(gen, projection="posterior", nu=0.3):
    gp = OnlineGP(1, nu=nu, projection=projection, noise_floor=1e-6)
    for x, y in stream(gen, 400, torch.sin):
        gp.observe(x, y)
    gp.gp.set_hyperparameters(lengthscale=1.0, outputscale=1.0, noise=1e-4)
    return gp


def test_distance_criterion_euclidean_and_scaled():
    gp = OnlineGP(2, nu=0.5)
    assert gp.observe([0.0, 0.0], 1.0)
    assert not gp.observe([0.3, 0.3], 1.0)  # distance 0.42 <= 0.5
    assert gp.observe([0.4, 0.4], 1.0)  # 0.57 > 0.5
    assert len(gp) == 2
    scaled = OnlineGP(2, nu=0.5, scales=[1.0, 0.1])
    scaled.observe([0.0, 0.0], 0.0)
    assert scaled.observe([0.0, 0.06], 0.0)  # 0.06 / 0.1 = 0.6 > 0.5
    assert not scaled.observe([0.4, 0.0], 0.0)


def test_the_lengthscale_distance_is_gone():
    """Measured to starve the support set (docs/history.md): the setting was deleted."""
    with pytest.raises(TypeError, match="distance"):
        OnlineGP(1, nu=0.5, distance="lengthscale")  # type: ignore[call-arg]


def test_periodic_distance_wraps():
    gp = OnlineGP(2, nu=0.5, periodic=[0])
    gp.observe([math.pi - 0.1, 0.0], 0.0)
    assert not gp.observe([-math.pi + 0.1, 0.0], 0.0)  # 0.2 apart across the cut
    assert len(gp) == 1


def test_capacity_bounds_a_long_stream_and_drops_the_oldest(gen):
    gp = OnlineGP(2, nu=0.05, capacity=50, projection="none")
    first = None
    for i in range(10_000):
        x = torch.rand(2, generator=gen, dtype=torch.float64) * 10
        added = gp.observe(x, float(i))
        if first is None and added:
            first = x
        assert len(gp) <= 50
    assert len(gp) == 50 and gp.n_evicted == gp.n_added - 50
    # the survivors are the 50 most recent additions: targets are increasing observation indices
    t = gp.targets
    assert torch.all(t[1:] > t[:-1]) and t[-1] > 9_000
    assert not torch.any((gp.inputs - first).norm(dim=-1) < 1e-12)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES)
def test_incremental_factors_equal_full_recomputation(gen, dtype, device):
    gp = OnlineGP(2, num_outputs=2, nu=0.3, capacity=60, dtype=dtype, device=device)
    gp.gp.set_hyperparameters(lengthscale=0.7, outputscale=1.0, noise=1e-2)
    xq = torch.randn(10, 2, generator=gen, dtype=dtype).to(device)
    f = lambda x: torch.stack([x.sin().sum(), x.cos().prod()])
    for _ in range(300):
        x = (torch.rand(2, generator=gen, dtype=dtype) * 6 - 3).to(device)
        gp.observe(x, f(x))
        gp.predict(xq)  # keeps the cache warm so every step is incremental
    with torch.no_grad():
        L_inc = gp.gp.factor().L.clone()
        m_inc, v_inc = gp.predict(xq)
        gp.gp.refresh()
        m_full, v_full = gp.predict(xq)
        naive_m, naive_v = naive_posterior(gp.gp, xq)
    assert gp.n_projected > 0 and gp.n_evicted > 0
    tol = tolerances(dtype, loose=True).as_kwargs()
    torch.testing.assert_close(L_inc, gp.gp.factor().L, **tol)
    torch.testing.assert_close(m_inc, m_full, **tol)
    torch.testing.assert_close(v_inc, v_full, **tol)
    torch.testing.assert_close(m_full, naive_m, **tol)
    torch.testing.assert_close(v_full, naive_v, **tol)


def test_repeated_observation_converges_monotonically_without_overshoot(gen):
    gp = fitted_sine(gen)
    x = torch.tensor([0.77], dtype=torch.float64)
    n0 = len(gp)
    target = float(torch.sin(x)[0]) + 0.4
    errs = []
    for _ in range(30):
        gp.observe(x, target)
        errs.append(target - float(gp.predict(x.unsqueeze(0))[0][0]))
    assert len(gp) == n0
    # (1e-12: round-off once the error has converged to ~1e-15)
    assert all(e >= -1e-12 for e in errs), "overshoot: the prediction passed the observed value"
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:])), "not monotone"
    assert errs[-1] < 1e-3


def test_literal_eq9_overshoots_when_signal_dominates_noise(gen):
    gp = fitted_sine(gen)
    gp.projection = "literal"
    x = torch.tensor([0.77], dtype=torch.float64)
    target = float(torch.sin(x)[0]) + 0.4
    gp.observe(x, target)
    pred = float(gp.predict(x.unsqueeze(0))[0][0])
    hp = gp.gp.hyperparameters()
    assert float(hp.outputscale[0] / hp.noise[0]) > 100
    # one literal step overshoots the observed value by orders of magnitude
    assert pred - target > 10 * 0.4
    # and repeating it diverges, which is reported instead of corrupting the targets
    with pytest.raises(NumericalError, match="diverged"):
        for _ in range(1000):
            gp.observe(x, target)
    assert torch.isfinite(gp.targets).all()


@pytest.mark.parametrize("projection,expect_tracks", [("posterior", True), ("none", False)])
def test_tracking_a_changed_function(gen, projection, expect_tracks):
    gp = fitted_sine(gen, projection="posterior")
    gp.projection = projection
    n0 = len(gp)
    xq = torch.linspace(-2.8, 2.8, 57, dtype=torch.float64).unsqueeze(-1)
    shifted = lambda x: torch.sin(x) + 0.5
    reached = None
    for i, (x, y) in enumerate(stream(gen, 300, shifted, low=-2.8, high=2.8)):
        gp.observe(x, y)
        err = (gp.predict(xq)[0][:, 0] - shifted(xq[:, 0])).abs().max()
        if reached is None and err < 0.05:
            reached = i + 1
    assert len(gp) == n0, "the switch must be tracked without new support points"
    if expect_tracks:
        assert reached is not None and reached <= 150, reached
    else:
        assert reached is None


def test_bad_observations_change_nothing(gen):
    gp = OnlineGP(2, num_outputs=2, nu=0.1)
    for _ in range(20):
        x = torch.rand(2, generator=gen, dtype=torch.float64)
        gp.observe(x, x * 2)
    before = (gp.inputs.clone(), gp.targets.clone(), gp.data_version)
    for x, y, name in [
        ([0.0, float("nan")], [0.0, 0.0], "x"),
        ([0.0, 0.0, 0.0], [0.0, 0.0], "x"),
        ([0.0, 0.0], [float("inf"), 0.0], "y"),
        ([0.0, 0.0], [0.0], "y"),
        ("ab", [0.0, 0.0], "x"),
    ]:
        with pytest.raises(ValueError, match=name):
            gp.observe(x, y)
    assert torch.equal(gp.inputs, before[0]) and torch.equal(gp.targets, before[1])
    assert gp.data_version == before[2]
    for kwargs, name in [
        ({"nu": -1.0}, "nu"),
        ({"capacity": 0}, "capacity"),
        ({"projection": "x"}, "projection"),
    ]:
        with pytest.raises(ValueError, match=name):
            OnlineGP(2, **kwargs)


def test_state_dict_round_trip(gen):
    gp = OnlineGP(2, num_outputs=2, nu=0.1, periodic=[0])
    for _ in range(30):
        x = torch.rand(2, generator=gen, dtype=torch.float64)
        gp.observe(x, x)
    gp.gp.set_hyperparameters(lengthscale=0.4)
    other = OnlineGP(2, num_outputs=2, nu=0.1, periodic=[0])
    other.load_state_dict(gp.state_dict())
    xq = torch.rand(5, 2, generator=gen, dtype=torch.float64)
    assert len(other) == len(gp)
    assert torch.allclose(other.predict(xq)[0], gp.predict(xq)[0], atol=1e-12)


def test_wrapping_uses_the_gps_period():
    gp = OnlineGP(1, nu=0.2, periodic=[0], period=1.0)
    gp.observe([0.45], 0.0)
    assert not gp.observe([-0.45], 0.0)  # 0.1 apart across the cut of a period-1 coordinate
    gp.observe([2.3], 0.0)  # stored wrapped into [-0.5, 0.5)
    assert torch.all(gp.inputs.abs() <= 0.5)


def test_one_output_keeps_the_output_dimension():
    gp = OnlineGP(1, nu=0.1)
    gp.observe([0.0], 1.0)  # a scalar target for one output
    gp.add(torch.tensor([[1.0], [2.0]], dtype=torch.float64), torch.tensor([2.0, 3.0]))
    assert gp.targets.shape == (3, 1) and gp.num_outputs == 1
    m, v = gp.predict(torch.zeros(4, 1, dtype=torch.float64))
    assert m.shape == v.shape == (4, 1)
    assert gp.expected_mean(torch.zeros(4, 1), torch.ones(4, 1)).shape == (4, 1)
    gp.set_targets(torch.zeros(3, 1))
    gp.set_targets(torch.zeros(3))  # an n vector is accepted for one output
    with pytest.raises(ValueError, match="targets"):
        gp.set_targets(torch.zeros(3, 2))


def test_snapshot_is_a_consistent_copy(gen):
    gp = OnlineGP(2, num_outputs=2, nu=0.1)
    for _ in range(10):
        x = torch.rand(2, generator=gen, dtype=torch.float64)
        gp.observe(x, x)
    snap = gp.snapshot()
    assert snap.inputs.shape == (len(gp), 2) and snap.targets.shape == (len(gp), 2)
    assert snap.version == gp.data_version and snap.n_trained == 0
    assert torch.equal(snap.hyperparameters.lengthscale, gp.hyperparameters().lengthscale)
    snap.targets.add_(1.0)  # a copy
    assert not torch.equal(snap.targets, gp.targets)


def test_observe_announces_appends_evictions_projections_and_new_hyperparameters(gen):
    gp = OnlineGP(1, nu=0.5, capacity=2)
    seen: list[Change] = []
    gp.add_listener(seen.append)
    gp.observe([0.0], 0.0)  # added
    gp.observe([1.0], 0.0)  # added
    gp.observe([0.1], 1.0)  # projected: new targets
    gp.observe([2.0], 0.0)  # full: the oldest evicted, then added
    state = {k: v.clone() for k, v in gp.gp.state_dict().items()}
    gp.use_trained(state)
    assert gp.n_trained == 1
    assert [(c.kind, c.count) for c in seen] == [
        ("append", 1),
        ("append", 1),
        ("targets", 0),
        ("evict", 1),
        ("append", 1),
        ("hyperparameters", 0),
    ]
    assert gp.n_trained == 1
