"""Property-based tests (hypothesis): a rejected call leaves every model exactly as it was.

Random good and bad inputs are thrown, in random order, at ``OnlineGP.observe`` and at
``OnlineValueIteration.observe`` / ``act``. Each call either succeeds or raises an
``InputValidationError`` (a ``ValueError``) naming an argument; after a rejection the support
data, targets, hyperparameters, counters, cached factors' results and the random generator are
bit-for-bit what they were before.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchgpvi.errors import InputValidationError
from torchgpvi.gp import OnlineGP
from torchgpvi.presets import pendulum_agent

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
weird_float = st.sampled_from([math.nan, math.inf, -math.inf])


def vectors(n: int, elements=finite) -> st.SearchStrategy:
    """Good vectors of length ``n`` as lists, numpy arrays or tensors."""
    base = st.lists(elements, min_size=n, max_size=n)
    return st.one_of(
        base,
        base.map(np.asarray),
        base.map(lambda v: torch.tensor(v, dtype=torch.float64)),
        base.map(lambda v: torch.tensor(v, dtype=torch.float32)),
    )


def bad_vectors(n: int) -> st.SearchStrategy:
    """Inputs that must be rejected where a length-``n`` real vector is expected."""
    with_nan = st.tuples(
        st.lists(finite, min_size=n, max_size=n), st.integers(0, n - 1), weird_float
    )

    def poison(t):
        v, i, w = t
        v = list(v)
        v[i] = w
        return v

    return st.one_of(
        with_nan.map(poison),
        with_nan.map(lambda t: np.asarray(poison(t))),
        st.lists(finite, min_size=0, max_size=5).filter(lambda v: len(v) != n),  # wrong shape
        st.lists(st.lists(finite, min_size=n, max_size=n), min_size=2, max_size=3),  # 2-D
        st.just("not a number"),
        st.just(None),
        st.just([1.0, [2.0]]),  # ragged
        st.lists(st.booleans(), min_size=n, max_size=n).map(lambda v: torch.tensor(v)),
        st.lists(finite, min_size=n, max_size=n).map(lambda v: np.asarray(v) + 1j),
        st.lists(finite, min_size=n, max_size=n).map(lambda v: np.asarray(v, dtype=object)),
    )


def _freeze(v: object) -> object:
    if isinstance(v, torch.Tensor):
        return v.detach().clone()
    if isinstance(v, dict):
        return {k: _freeze(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(_freeze(x) for x in v)
    return v


def fingerprint(module: torch.nn.Module, extra: dict[str, object]) -> dict[str, object]:
    fp = {k: _freeze(v) for k, v in module.state_dict().items()}
    fp.update(extra)
    return fp


def assert_same(a: object, b: object, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.shape == b.shape and a.dtype == b.dtype, where
        assert torch.equal(a, b), where
    else:
        assert a == b, where


def gp_state(gp: OnlineGP) -> dict[str, object]:
    q = torch.linspace(-2, 2, 7, dtype=torch.float64).view(-1, 1).expand(7, gp.input_dim)
    mean, var = gp.predict(q)
    return fingerprint(
        gp,
        {
            "x": gp.inputs.clone(),
            "y": gp.targets.clone(),
            "pred_mean": mean.clone(),
            "pred_var": var.clone(),
            "counters": (gp.n_added, gp.n_projected, gp.n_evicted, gp.data_version, len(gp)),
        },
    )


def agent_state(agent) -> dict[str, object]:
    return fingerprint(
        agent,
        {
            "dyn_x": agent.dynamics.inputs.clone(),
            "dyn_y": agent.dynamics.targets.clone(),
            "val_x": agent.value.inputs.clone(),
            "val_y": agent.value.targets.clone(),
            "rng": agent.generator.get_state().clone(),
            "steps": agent.num_steps,
            "counters": (agent.dynamics.n_added, agent.dynamics.n_projected, agent.value.n_added),
        },
    )


gp_call = st.one_of(
    st.tuples(st.just("good"), vectors(3), vectors(2)),
    st.tuples(st.just("bad_x"), bad_vectors(3), vectors(2)),
    st.tuples(st.just("bad_y"), vectors(3), bad_vectors(2)),
)


@settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(calls=st.lists(gp_call, min_size=1, max_size=12))
def test_online_gp_observe_rejects_bad_input_and_changes_nothing(calls):
    gp = OnlineGP(3, 2, nu=0.3, capacity=6, periodic=(0,))
    for kind, x, y in calls:
        before = gp_state(gp)
        try:
            gp.observe(x, y)
        except InputValidationError as exc:
            assert kind != "good", exc
            assert str(exc).split(":")[0] in ("x", "y"), exc
            assert_same(before, gp_state(gp))
        else:
            assert kind == "good"


@pytest.fixture(scope="module")
def agent_factory():
    def make():
        return pendulum_agent(0, background=False, value_points=8, n_actions=5, train_every=10**6)

    return make


state_v = vectors(2, st.floats(-4.0, 4.0, allow_nan=False))
good_action = vectors(1, st.floats(-5.0, 5.0, allow_nan=False))
bad_action = st.one_of(
    bad_vectors(1),
    st.floats(5.001, 1e6).map(lambda a: [a]),
    st.floats(-1e6, -5.001).map(lambda a: np.asarray([a])),
)
agent_call = st.one_of(
    st.tuples(st.just("observe"), st.just("good"), state_v, good_action, state_v),
    st.tuples(st.just("observe"), st.just("state"), bad_vectors(2), good_action, state_v),
    st.tuples(st.just("observe"), st.just("action"), state_v, bad_action, state_v),
    st.tuples(st.just("observe"), st.just("next_state"), state_v, good_action, bad_vectors(2)),
    st.tuples(st.just("act"), st.just("good"), state_v, st.booleans(), st.none()),
    st.tuples(st.just("act"), st.just("state"), bad_vectors(2), st.booleans(), st.none()),
)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,  # seeded: the same examples on every run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(calls=st.lists(agent_call, min_size=1, max_size=8))
def test_agent_observe_and_act_reject_bad_input_and_change_nothing(agent_factory, calls):
    agent = agent_factory()
    for method, kind, a, b, c in calls:
        before = agent_state(agent)
        try:
            if method == "observe":
                agent.observe(a, b, c)
            else:
                out = agent.act(a, explore=b)
                assert out.shape == (1,) and -5.0 <= out[0] <= 5.0
        except InputValidationError as exc:
            assert kind != "good", exc
            assert str(exc).split(":")[0] == kind, exc
            assert_same(before, agent_state(agent))
        else:
            assert kind == "good"
