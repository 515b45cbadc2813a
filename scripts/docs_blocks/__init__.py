"""Numbers in the README and the docs, rendered from the results files (never typed by hand).

Repository tooling, not part of the installed library: ``scripts/render_docs.py`` and
``scripts/reproduce_all.py`` run it, the tests import it as ``scripts.docs_blocks``.

A document marks each generated block::

    <!-- results:NAME:start -->
    ... (rewritten by scripts/render_docs.py) ...
    <!-- results:NAME:end -->

:data:`BLOCKS` maps ``NAME`` to the function (in :mod:`.pendulum`, :mod:`.blimp`,
:mod:`.timing`) that renders it from the results files under
``docs/data/`` (paths relative to the repository root). :func:`sync` rewrites every marked
block of the given documents, or (``check=True``) only reports the stale ones, which is what the
test suite does: a results file regenerated at a new default without re-rendering the docs
fails the tests, so no stale number survives a moved default.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path

from torchgpvi.errors import InputValidationError

from . import blimp, pendulum, timing
from .blimp import blimp_figures
from .files import CURRENT, current, current_files, load, plain
from .pendulum import curve_row

__all__ = [
    "BLOCK",
    "BLOCKS",
    "CURRENT",
    "DOCUMENTS",
    "current_files",
    "headline",
    "render_block",
    "render_text",
    "sync",
]

DOCUMENTS = ("README.md", "docs/performance.md", "docs/experiments.md", "docs/history.md")
"""The documents :func:`sync` looks at by default (relative to the repository root)."""

BLOCK = re.compile(
    r"(<!-- results:(?P<name>[a-z0-9-]+):start -->\n)(?P<body>.*?)(<!-- results:(?P=name):end -->)",
    re.S,
)


def headline(root: str | Path = ".") -> dict[str, object]:
    """The headline figures of whichever parts of ``torchgpvi reproduce all`` have results
    under ``root`` (what its ``index.json`` records): per learning curve :func:`curve_row`,
    GPDP's median and quartiles as multiples of the optimum, Fig. 1's medians from episode 5
    and :func:`blimp_figures`."""
    root = Path(root)
    index = load(root, f"{CURRENT}/index.json") if (root / CURRENT / "index.json").exists() else {}
    parts = index.get("parts", {})
    out: dict[str, object] = {}
    if "curves" in parts:
        out["curves"] = [curve_row(load(root, rel)) for rel in current_files(root, "curves")]
    if "gpdp" in parts:
        g = current(root, "gpdp")["summary"]
        opt = g["optimum"]
        out["gpdp"] = {
            "median": g["median"] / opt,
            "q25": g["q25"] / opt,
            "q75": g["q75"] / opt,
            "converged": g["converged"],
        }
    if "pendulum-figures" in parts:
        data = current(root, "pendulum-figures")
        opt = float(data["optimum"])
        out["pendulum-figures"] = {
            k: None if v["median_from_episode_5"] is None else v["median_from_episode_5"] / opt
            for k, v in data["settings"].items()
        }
    if "blimp" in parts:
        out["blimp"] = blimp_figures(current(root, "blimp"))
    return plain(out)


BLOCKS: dict[str, Callable[[Path], str]] = {
    **pendulum.BLOCKS,
    **blimp.BLOCKS,
    **timing.BLOCKS,
}
"""Block name -> renderer (the repository root -> the block's markdown)."""


# ------------------------------------------------------------------ rendering
def render_block(name: str, root: str | Path = ".") -> str:
    """The markdown of block ``name`` from the results files under ``root``.

    Raises:
        InputValidationError: naming ``name`` if no such block exists.
    """
    if name not in BLOCKS:
        raise InputValidationError(f"name: no results block {name!r} (known: {sorted(BLOCKS)})")
    return BLOCKS[name](Path(root))


def render_text(text: str, root: str | Path = ".") -> str:
    """``text`` with every marked block re-rendered (unknown names raise, naming them)."""

    def sub(m: re.Match[str]) -> str:
        return m.group(1) + render_block(m.group("name"), root) + m.group(4)

    return BLOCK.sub(sub, text)


def sync(
    root: str | Path = ".", documents: Sequence[str] = DOCUMENTS, *, check: bool = False
) -> list[str]:
    """Re-render the marked blocks of ``documents`` (relative to ``root``).

    Args:
        root: the repository root.
        documents: the files to look at.
        check: only report, write nothing.

    Returns:
        the documents whose blocks were (``check``: would be) rewritten.
    """
    root = Path(root)
    stale = []
    for rel in documents:
        path = root / rel
        text = path.read_text()
        new = render_text(text, root)
        if new != text:
            stale.append(rel)
            if not check:
                tmp = path.with_suffix(path.suffix + ".tmp")
                tmp.write_text(new)
                tmp.replace(path)
    return stale
