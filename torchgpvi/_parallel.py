"""Run independent jobs (seeds) in worker processes, one torch thread each, in order."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError

R = TypeVar("R")


def check_seeds(seeds: Sequence[int], name: str) -> tuple[int, ...]:
    """``seeds`` as a non-empty tuple of distinct integers >= 0 (errors name ``name``)."""
    try:
        out = tuple(seeds)
    except TypeError as exc:
        raise InputValidationError(f"{name}: expected a sequence of integers") from exc
    if not out:
        raise InputValidationError(f"{name}: expected at least one seed")
    out = tuple(check_int(s, name, minimum=0) for s in out)
    if len(set(out)) != len(out):
        raise InputValidationError(f"{name}: seeds must be distinct, got {list(out)}")
    return out


def _worker(job: tuple[Callable[..., R], tuple[Any, ...], dict[str, Any]]) -> R:
    import torch

    torch.set_num_threads(1)
    fn, args, kwargs = job
    return fn(*args, **kwargs)


def parallel_map(
    fn: Callable[..., R],
    calls: Sequence[tuple[tuple[Any, ...], dict[str, Any]]],
    jobs: int,
    on_result: Callable[[R], None] | None,
) -> list[R]:
    """``[fn(*a, **k) for a, k in calls]``, in ``jobs`` processes if ``jobs > 1`` (in order)."""
    if jobs == 1 or len(calls) == 1:
        out = []
        for a, k in calls:
            res = fn(*a, **k)
            if on_result is not None:
                on_result(res)
            out.append(res)
        return out
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_worker, (fn, a, k)) for a, k in calls]
        out = []
        for fut in futures:
            res = fut.result()
            if on_result is not None:
                on_result(res)
            out.append(res)
        return out
