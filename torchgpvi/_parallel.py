"""Run independent jobs (seeds x settings) in worker processes, one torch thread each, in order.

Two backends, the same results in the same order:

* ``"process"`` (the default): a local :class:`~concurrent.futures.ProcessPoolExecutor` of
  ``jobs`` workers (``jobs = 1``: in this process);
* ``"ray"`` (``pip install torchgpvi[ray]``): one Ray task per job, one CPU each. ``address``
  is what :func:`ray.init` takes (``"auto"``, ``"ray://head:10001"``); ``None`` uses
  ``RAY_ADDRESS`` if set, else starts a local instance with ``jobs`` CPUs. Ray's own
  initialisation is reused if this process already made one.

:func:`use_backend` sets the backend for every later :func:`parallel_map` (the scripts'
``--backend`` / ``--ray-address`` options).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from torchgpvi._validation import check_int
from torchgpvi.errors import InputValidationError, TorchGPVIError

R = TypeVar("R")

BACKENDS = ("process", "ray")
_DEFAULT: dict[str, str | None] = {"backend": "process", "address": None}


def use_backend(backend: str = "process", address: str | None = None) -> None:
    """Run every later :func:`parallel_map` on ``backend`` (see the module docs).

    Raises:
        InputValidationError: naming ``backend`` or ``address``.
    """
    if backend not in BACKENDS:
        raise InputValidationError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if address is not None and (not isinstance(address, str) or not address):
        raise InputValidationError(f"address: expected a non-empty string, got {address!r}")
    if address is not None and backend != "ray":
        raise InputValidationError("address: only the ray backend takes an address")
    _DEFAULT.update(backend=backend, address=address)


def add_backend_arguments(parser: Any) -> None:
    """``--backend`` and ``--ray-address`` on an :class:`argparse.ArgumentParser` (the
    benchmark scripts); :func:`use_backend_from` applies them."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="process: a local pool of --jobs workers; ray: Ray tasks (pip install torchgpvi[ray])",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        help="the Ray cluster, as ray.init takes it (default: RAY_ADDRESS or a local instance)",
    )


def use_backend_from(args: Any) -> None:
    """:func:`use_backend` with the parsed :func:`add_backend_arguments` options."""
    use_backend(args.backend, args.ray_address)


def current_backend() -> tuple[str, str | None]:
    """``(backend, address)`` that :func:`parallel_map` uses."""
    return str(_DEFAULT["backend"]), _DEFAULT["address"]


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


def _ray_map(
    fn: Callable[..., R],
    calls: Sequence[tuple[tuple[Any, ...], dict[str, Any]]],
    jobs: int,
    on_result: Callable[[R], None] | None,
    address: str | None,
) -> list[R]:
    try:
        import ray
    except ImportError as exc:
        raise TorchGPVIError(
            "backend 'ray': ray is not installed (pip install 'torchgpvi[ray]')"
        ) from exc
    if not ray.is_initialized():
        if address is None and not os.environ.get("RAY_ADDRESS"):
            ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    task = ray.remote(num_cpus=1)(_worker)
    refs = [task.remote((fn, a, k)) for a, k in calls]
    out = []
    for ref in refs:  # in order, each result handed on as soon as it and those before it are in
        res = ray.get(ref)
        if on_result is not None:
            on_result(res)
        out.append(res)
    return out


def parallel_map(
    fn: Callable[..., R],
    calls: Sequence[tuple[tuple[Any, ...], dict[str, Any]]],
    jobs: int,
    on_result: Callable[[R], None] | None,
) -> list[R]:
    """``[fn(*a, **k) for a, k in calls]`` on the current backend (:func:`use_backend`), in
    order: ``jobs`` local processes (``jobs = 1``: this process), or Ray tasks."""
    backend, address = current_backend()
    if backend == "ray":
        return _ray_map(fn, calls, jobs, on_result, address)
    if jobs == 1 or len(calls) == 1:
        out = []
        for a, k in calls:
            res = fn(*a, **k)
            if on_result is not None:
                on_result(res)
            out.append(res)
        return out
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        futures = [pool.submit(_worker, (fn, a, k)) for a, k in calls]
        out = []
        for fut in futures:
            res = fut.result()
            if on_result is not None:
                on_result(res)
            out.append(res)
    except BaseException:  # Ctrl-C or a failed job: the workers stop now, not after their jobs
        _terminate(pool)
        raise
    pool.shutdown()
    return out


def _ignore_sigint() -> None:
    """A worker's initializer: Ctrl-C (SIGINT to the whole process group) is the parent's to
    handle; the parent then stops the workers (:func:`_terminate`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool``'s workers at once: SIGTERM, then SIGKILL after 1 s. (``shutdown`` alone
    waits for the running jobs; Python 3.14's ``terminate_workers`` does this.)"""
    procs = list(getattr(pool, "_processes", {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 1.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)
    pool.shutdown(wait=False, cancel_futures=True)
