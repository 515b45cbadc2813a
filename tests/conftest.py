"""Shared fixtures: seeded generators, the device list (CUDA only when present)."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.testing import DTYPES, devices, seeded

# One intra-op thread: the suite is run on shared 2-core machines, where OpenMP barriers
# between two threads turn millisecond ops into tens of milliseconds under load.
torch.set_num_threads(1)


DEVICES = devices()


@pytest.fixture
def gen() -> torch.Generator:
    """A seeded CPU generator; every test that draws numbers uses one."""
    return seeded(1234)


@pytest.fixture(params=DEVICES)
def device(request: pytest.FixtureRequest) -> str:
    """Each available device (CPU; CUDA when present)."""
    return request.param


@pytest.fixture(params=DTYPES, ids=lambda t: str(t).removeprefix("torch."))
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    """float32 and float64."""
    return request.param


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    skip = pytest.mark.skip(reason="no CUDA device")
    for item in items:
        if "cuda" in item.keywords and not torch.cuda.is_available():
            item.add_marker(skip)
