#!/usr/bin/env python
"""Regenerate every result the docs quote and re-render the docs from it (a source checkout).

    python scripts/reproduce_all.py [--root ROOT] [--no-render] [OPTIONS]

Runs the library's ``torchgpvi reproduce all [OPTIONS]`` (every option but ``--out`` and
``--figures``, which this script sets) with its results files into ``<root>/docs/data/current``
and its figures into ``<root>/docs/figures``, records the headline figures in that folder's
``index.json``, then (unless ``--no-render``) re-renders every marked block of the README and
the docs from the new files (``scripts/docs_blocks``), so no number in them is older than the
files. ``--root`` is the checkout (default: this one); ``--quick`` (toy sizes) is refused for
this checkout, since it would overwrite its results: give ``--root`` a copy.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.docs_blocks import CURRENT, DOCUMENTS, headline, sync
from torchgpvi.cli import reproduce_all

CHECKOUT = Path(__file__).resolve().parents[1]
FIGURES = "docs/figures"


def _split(argv: Sequence[str]) -> tuple[Path, bool, list[str]]:
    """This script's own options (``--root``, ``--no-render``) and the library command's."""
    root, render, rest = CHECKOUT, True, []
    it = iter(argv)
    for a in it:
        if a == "--root" or a.startswith("--root="):
            value = a.partition("=")[2] if "=" in a else next(it, "")
            root = Path(value)
        elif a == "--no-render":
            render = False
        else:
            rest.append(a)
    return root, render, rest


def _refusal(root: Path, rest: Sequence[str]) -> str | None:
    """Why these options cannot run, or ``None``."""
    if not root.is_dir():
        return f"--root {root}: not a folder"
    for flag in ("--out", "--figures"):
        if any(a == flag or a.startswith(flag + "=") for a in rest):
            return f"{flag}: set by this script (<root>/{CURRENT}, <root>/{FIGURES})"
    if "--quick" in rest and root.resolve() == CHECKOUT:
        return (
            f"--quick --root {root}: a smoke test would overwrite this checkout's results; "
            "give --root a copy of the docs"
        )
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Returns the exit status (2 for refused options, before any work)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "-h" in argv or "--help" in argv:
        print(__doc__)
        return reproduce_all.main(["--help"])
    root, render, rest = _split(argv)
    why = _refusal(root, rest)
    if why is not None:
        print(f"reproduce_all.py: error: {why}", file=sys.stderr)
        return 2
    data = root / CURRENT
    rc = reproduce_all.main([*rest, "--out", str(data), "--figures", str(root / FIGURES)])
    if rc != 0:
        return rc
    index_path = data / "index.json"
    index = json.loads(index_path.read_text())
    index["headline"] = headline(root)
    index_path.write_text(json.dumps(index, indent=2) + "\n")
    if render:
        changed = sync(root, [d for d in DOCUMENTS if (root / d).exists()])
        print(f"re-rendered {', '.join(changed) if changed else 'nothing (already current)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
