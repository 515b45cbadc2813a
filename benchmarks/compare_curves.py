#!/usr/bin/env python
"""Learning curves side by side, from ``benchmarks/learning_curve.py --json`` results files.

    python benchmarks/compare_curves.py docs/data/exploration/*.json

One row per file: its seeds and overrides, the median error ratio (to the DP optimum) at
episodes 3, 5 and the last, the fraction of seed-episodes within 1.10x over episodes 3 on, the
episode from which the median stays within 1.10x, and the transitions until the median is
first within 1.05x (:func:`torchgpvi.statistics.curve_figures`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.docs_blocks.pendulum import curve_row, curves_table


def row(path: str) -> dict[str, object]:
    """The figures of one results file (:func:`~scripts.docs_blocks.curve_row`)."""
    with open(path) as f:
        return {"file": path, **curve_row(json.load(f))}


def main(argv: list[str] | None = None) -> list[dict[str, object]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    a = ap.parse_args(argv)
    rows = [row(p) for p in a.files]
    print(curves_table([(str(r["settings"]), r) for r in rows]))
    return rows


if __name__ == "__main__":
    main()
