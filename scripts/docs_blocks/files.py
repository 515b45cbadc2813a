"""The results files the blocks read, and the number formats they share."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from torchgpvi.errors import InputValidationError

__all__ = ["CURRENT", "current", "current_files", "fmt", "load", "plain", "sci", "span"]


def load(root: Path, rel: str) -> dict:
    """The JSON results file ``rel`` (relative to the repository root ``root``)."""
    with open(root / rel) as fh:
        return json.load(fh)


CURRENT = "docs/data/current"
"""Where ``torchgpvi reproduce all`` writes the results at the current defaults (its
``index.json`` names each part's files)."""


def current_files(root: Path, part: str) -> list[str]:
    """The results files (relative to ``root``) of one part of ``torchgpvi reproduce all``,
    from ``docs/data/current/index.json``.

    Raises:
        InputValidationError: naming the part, if the index or the part is missing.
    """
    path = root / CURRENT / "index.json"
    if not path.exists():
        raise InputValidationError(f"part: {path} is missing; run `torchgpvi reproduce all`")
    parts = load(root, f"{CURRENT}/index.json").get("parts", {})
    if part not in parts:
        raise InputValidationError(
            f"part: {part!r} is not in {path}; run `torchgpvi reproduce all --parts {part}`"
        )
    return [f"{CURRENT}/{f}" for f in parts[part]["files"] if f.endswith(".json")]


def current(root: Path, part: str, index: int = 0) -> dict:
    """The ``index``-th results file of one part of ``torchgpvi reproduce all``."""
    return load(root, current_files(root, part)[index])


def sci(x: float) -> str:
    """``1e-06`` -> ``1e-6``."""
    return f"{x:.0e}".replace("e-0", "e-").replace("e+0", "e")


def fmt(v: object, spec: str) -> str:
    """``v`` in ``spec``, ``-`` for ``None`` (a table cell)."""
    return "-" if v is None else format(v, spec)


def span(lo: float, hi: float, spec: str = ".0f") -> str:
    """``lo-hi``, or one number where they agree in the format shown."""
    a, b = format(lo, spec), format(hi, spec)
    return a if a == b else f"{a}-{b}"


def plain(obj: object) -> object:
    """``obj`` with numpy arrays and scalars as lists and Python numbers (JSON-ready)."""
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
