#!/usr/bin/env python
"""Render the numbers of the README and the docs from the results files in ``docs/data/``.

    python scripts/render_docs.py            # rewrite every <!-- results:NAME:start --> block
    python scripts/render_docs.py --check    # exit 1 naming the documents that are stale

The blocks and their results files: ``scripts/docs_blocks/`` (repository tooling, not part of
the installed library). The test suite runs the check, so a results file regenerated without
re-rendering fails the tests.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.docs_blocks import DOCUMENTS, sync


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="report stale documents, write nothing")
    p.add_argument("--root", default=str(Path(__file__).resolve().parent.parent))
    p.add_argument("documents", nargs="*", default=list(DOCUMENTS))
    a = p.parse_args(argv)
    stale = sync(a.root, a.documents, check=a.check)
    for doc in stale:
        print(f"{doc}: {'stale (run scripts/render_docs.py)' if a.check else 'rendered'}")
    return 1 if a.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
