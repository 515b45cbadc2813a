"""What a results file was measured on: the date, the versions, the machine and the commit.

Every results file the experiments write (``torchgpvi reproduce all``, GPDP over seeds, the
benchmarks of a source checkout) records :func:`machine` under ``"machine"``, so a number can
be traced to the code and the hardware that produced it.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

import torch

__all__ = ["machine"]

_CHECKOUT = Path(__file__).resolve().parent.parent
"""The source checkout this package was imported from, if it is one (see :func:`_git_state`)."""


def machine(device: torch.device | str) -> dict[str, object]:
    """What the figures were measured on.

    Args:
        device: the device the figures were measured on (``"cpu"``, ``"cuda:0"``).

    Returns:
        ``date`` (ISO), ``python``, ``torch``, ``gpytorch``, ``platform``, ``processor``,
        ``torch_threads``, ``device``, ``cpu_count``, ``load_average_1min``; in a source
        checkout ``commit`` and ``library_modified`` (uncommitted changes under ``torchgpvi/``);
        on CUDA ``cuda_device`` (its name).
    """
    device = torch.device(device)
    info: dict[str, object] = {
        "date": datetime.date.today().isoformat(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
    }
    try:
        import gpytorch

        info["gpytorch"] = gpytorch.__version__
    except ImportError:  # pragma: no cover - gpytorch is a dependency
        pass
    info["cpu_count"] = os.cpu_count()
    try:
        info["load_average_1min"] = os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover - not on every platform
        pass
    info.update(_git_state())
    if device.type == "cuda":
        info["cuda_device"] = torch.cuda.get_device_name(device)
    return info


def _git_state() -> dict[str, object]:
    """The commit measured and whether the library had uncommitted changes; empty unless this
    package was imported from a source checkout (an installed wheel has no commit)."""
    if not (_CHECKOUT / "pyproject.toml").exists() or not (_CHECKOUT / ".git").exists():
        return {}
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=_CHECKOUT,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "torchgpvi"],
            cwd=_CHECKOUT,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {}
    if not commit:
        return {}
    return {"commit": commit, "library_modified": bool(dirty)}
