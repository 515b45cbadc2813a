"""The seed x setting sweeps: a local process pool by default, Ray on request, the same results."""

from __future__ import annotations

import numpy as np
import pytest

from torchgpvi import _parallel  # noqa: F401  (the module under test)
from torchgpvi.errors import InputValidationError, TorchGPVIError
from torchgpvi.experiments.pendulum_curves import Setting, run_learning_curves


def _square(x: int) -> int:
    return x * x


@pytest.fixture(autouse=True)
def _restore_backend():
    before = _parallel.current_backend()
    yield
    _parallel.use_backend(*before)


def test_the_backend_is_validated_and_named():
    assert _parallel.current_backend() == ("process", None)
    for kw, name in [
        ({"backend": "dask"}, "backend"),
        ({"backend": "ray", "address": ""}, "address"),
        ({"backend": "process", "address": "auto"}, "address"),
    ]:
        with pytest.raises(InputValidationError, match=name):
            _parallel.use_backend(**kw)
    assert _parallel.current_backend() == ("process", None)  # a rejected call changes nothing


def test_the_process_pool_keeps_the_order_and_hands_on_each_result():
    seen = []
    out = _parallel.parallel_map(_square, [((i,), {}) for i in range(5)], 2, seen.append)
    assert out == seen == [0, 1, 4, 9, 16]


def test_without_ray_the_ray_backend_says_how_to_get_it(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("no ray here")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    _parallel.use_backend("ray")
    with pytest.raises(TorchGPVIError, match=r"torchgpvi\[ray\]"):
        _parallel.parallel_map(_square, [((2,), {})], 1, None)


@pytest.mark.slow
def test_a_small_sweep_on_a_local_ray_instance_gives_the_process_pools_results():
    """Two settings x two seeds x one episode: bit-identical learning curves (the deterministic
    agent), in the same order, from a local Ray instance and from the process pool."""
    ray = pytest.importorskip("ray")
    settings = [Setting("preset"), Setting("nu_d=0.5", {"nu_dynamics": 0.5})]
    kw = {"settings": settings, "seeds": [0, 1], "episodes": 1, "jobs": 2}
    local = run_learning_curves(**kw)
    _parallel.use_backend("ray")
    try:
        order = []
        remote = run_learning_curves(**kw, on_run=lambda r: order.append(r.seed))
    finally:
        ray.shutdown()
    assert order == [0, 1, 0, 1]
    for a, b in zip(local, remote):
        assert a.setting == b.setting
        np.testing.assert_array_equal(a.errors, b.errors)
