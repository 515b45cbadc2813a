"""Numerical switches as context managers (in the manner of ``gpytorch.settings``).

Each setting is a class with a class-level value, a ``value()`` accessor, and a context manager
that sets it for the duration of a ``with`` block (thread-global, as in GPyTorch)::

    with torchgpvi.settings.jitter_escalation(initial=1e-8, max_tries=6):
        gp.predict(x)

The names differ from GPyTorch's on purpose: ``gpytorch.settings.cholesky_jitter`` sets a fixed
jitter that GPyTorch's own solves add; torchgpvi's factorisations do not read it, and
:class:`jitter_escalation` (formerly ``cholesky_jitter``, renamed for that clash) has no
effect on GPyTorch.
"""

from __future__ import annotations

from typing import Any

from torchgpvi.errors import InputValidationError


class _Setting:
    _value: Any

    def __init__(self, value: Any) -> None:
        self._new = value

    @classmethod
    def value(cls) -> Any:
        return cls._value

    def __enter__(self) -> _Setting:
        self._old = type(self)._value
        type(self)._value = self._new
        return self

    def __exit__(self, *exc: object) -> None:
        type(self)._value = self._old


class jitter_escalation(_Setting):
    """Jitter escalation for torchgpvi's Cholesky factorisations (:mod:`torchgpvi.gp.linalg`).

    A failed factorisation of ``A`` is retried with ``A + j I`` for ``j = initial * scale**i``
    (``j`` is relative to the mean of ``diag(A)``), up to ``max_tries`` times; each retry emits a
    :class:`~torchgpvi.errors.NumericalWarning`. Defaults: ``initial=1e-10``, ``scale=10``,
    ``max_tries=8`` (so at most ``1e-3`` of the diagonal's scale).
    """

    _value = (1e-10, 10.0, 8)

    def __init__(self, initial: float = 1e-10, scale: float = 10.0, max_tries: int = 8) -> None:
        if not initial > 0:
            raise InputValidationError(f"initial: must be > 0, got {initial!r}")
        if not scale > 1:
            raise InputValidationError(f"scale: must be > 1, got {scale!r}")
        if not max_tries >= 1:
            raise InputValidationError(f"max_tries: must be >= 1, got {max_tries!r}")
        super().__init__((float(initial), float(scale), int(max_tries)))


class validate_inputs(_Setting):
    """Check public inputs for NaN/inf and shapes (default ``True``).

    Each check costs one host sync; turn it off only in trusted, profiled inner loops.
    """

    _value = True

    def __init__(self, state: bool = True) -> None:
        super().__init__(bool(state))


class query_chunk_size(_Setting):
    """Queries per block in batched predictions (default 512).

    Predictions for ``q`` queries against ``n`` support points are computed in blocks of this
    many rows, which keeps the ``block x n`` temporaries small enough to be reused by the
    allocator; results do not depend on it.
    """

    _value = 512

    def __init__(self, size: int = 512) -> None:
        if int(size) < 1:
            raise ValueError("query_chunk_size: must be >= 1")
        super().__init__(int(size))


class fixed_query_cache_mb(_Setting):
    """Memory budget (MiB) of one :class:`~torchgpvi.gp.FixedQueries` cache (default 1024).

    The cache keeps the ``k x q x n`` cross-covariance (``q`` queries, ``n`` support points,
    ``k`` outputs; 656 MiB for the pendulum's GP^d at 1,000 value states x 41 actions x 1,000
    dynamics points in float64); above the budget every call recomputes in blocks instead
    (measured 18x slower at that size).
    """

    _value = 1024.0

    def __init__(self, mb: float = 1024.0) -> None:
        if not float(mb) >= 0:
            raise ValueError("fixed_query_cache_mb: must be >= 0")
        super().__init__(float(mb))
