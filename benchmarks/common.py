"""Timing helpers shared by the scripts in ``benchmarks/`` (repository tooling, not installed).

A benchmark runs as a script (``python benchmarks/run.py``: its first lines put the checkout on
``sys.path``), as a module (``python -m benchmarks.run``) and imported by a test
(``from benchmarks import run``). What a results file records about the machine is the
library's :func:`torchgpvi.provenance.machine` (the experiments' results files record it too).

Every figure is a wall-clock time from :func:`time.perf_counter`, after warm-up calls, with CUDA
synchronised around each repetition; the summary is the median and the 90th percentile.
"""

from __future__ import annotations

import json
import math
import resource
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from torchgpvi.provenance import machine

__all__ = [
    "Timing",
    "fmt_ms",
    "header",
    "machine",
    "measure",
    "measure_with_setup",
    "rss_mb",
    "summarise",
    "table",
    "write_json",
]


@dataclass(frozen=True)
class Timing:
    """Summary of repeated wall-clock measurements, in seconds."""

    median: float
    p90: float
    reps: int

    def ms(self) -> str:
        """``median / p90`` in milliseconds, for a table cell."""
        return f"{fmt_ms(self.median)} / {fmt_ms(self.p90)}"


def fmt_ms(seconds: float) -> str:
    """Milliseconds with three significant digits (``0.0123``, ``4.56``, ``789``, ``12300``)."""
    ms = seconds * 1e3
    if ms == 0 or not math.isfinite(ms):
        return f"{ms:g}"
    digits = max(0, 2 - int(math.floor(math.log10(abs(ms)))))
    return f"{ms:.{digits}f}"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(
    fn: Callable[[], object],
    reps: int,
    *,
    warmup: int = 2,
    device: torch.device | str = "cpu",
) -> Timing:
    """Time ``fn()`` ``reps`` times after ``warmup`` untimed calls.

    Args:
        fn: the work to time (its result is discarded).
        reps: timed repetitions (>= 1).
        warmup: untimed calls first (allocator, caches, lazy initialisation).
        device: synchronised before and after each call when it is a CUDA device.
    """
    device = torch.device(device)
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return summarise(times)


def measure_with_setup(
    setup: Callable[[], object],
    fn: Callable[[], object],
    reps: int,
    *,
    warmup: int = 1,
    device: torch.device | str = "cpu",
) -> Timing:
    """Like :func:`measure`, with an untimed ``setup()`` before every call (e.g. a state reset)."""
    device = torch.device(device)
    for _ in range(warmup):
        setup()
        fn()
    times = []
    for _ in range(reps):
        setup()
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return summarise(times)


def summarise(times: Sequence[float]) -> Timing:
    """Median and nearest-rank 90th percentile of ``times`` (seconds)."""
    s = sorted(times)
    p90 = s[min(len(s) - 1, math.ceil(0.9 * len(s)) - 1)]
    return Timing(statistics.median(s), p90, len(s))


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """An aligned plain-text table: text columns left-aligned, numeric-looking ones right."""
    cells = [[str(c) for c in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]

    def numeric(col: int) -> bool:
        vals = [r[col] for r in cells[1:] if r[col] not in ("", "-")]
        return bool(vals) and all(v[:1].isdigit() or v[:1] in "<>~" for v in vals)

    right = [numeric(i) for i in range(len(headers))]

    def line(r: Sequence[str]) -> str:
        return "  ".join(
            c.rjust(w) if right[i] else c.ljust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(cells[0]), rule] + [line(r) for r in cells[1:]])


def header(title: str, info: dict[str, object]) -> str:
    """A one-paragraph header naming the machine."""
    keys = (
        "date",
        "commit",
        "library_modified",
        "torch",
        "gpytorch",
        "device",
        "torch_threads",
        "cpu_count",
        "load_average_1min",
    )
    return title + "\n" + ", ".join(f"{k}={info[k]}" for k in keys if k in info)


def write_json(path: str | Path, payload: dict[str, object]) -> None:
    """Write ``payload`` (dataclasses converted) as indented JSON, creating parent folders."""

    def default(o: object) -> object:
        if hasattr(o, "__dataclass_fields__"):
            return asdict(o)  # type: ignore[arg-type]
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(payload, indent=2, default=default) + "\n")


def rss_mb() -> float:
    """Resident set size of this process now (MiB), from /proc (Linux); the peak where /proc
    is missing."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # pragma: no cover
