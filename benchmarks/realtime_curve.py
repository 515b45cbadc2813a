#!/usr/bin/env python
"""The real-time learning curve beside the synchronous one, from two results files.

    python benchmarks/realtime_curve.py docs/data/realtime_10seeds_20ep.json \
        docs/data/eviction_150_250.json

The first file is ``benchmarks/realtime.py --json`` (its ``rows``: seed, episode, eval error);
the second the synchronous curve at the same settings, either ``benchmarks/eviction.py --json``
(``--rule`` picks its column, default ``informative``) or ``benchmarks/learning_curve.py
--json``. Per episode: the median eval error over seeds as a ratio to the DP optimum, its
quartiles, and the seeds within 1.10x; then, from episode ``--from`` (5) on, the episodes whose
median is within 1.10x and the fraction of seed-episodes within 1.10x, for both.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.docs_blocks.pendulum import realtime_comparison


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("realtime")
    ap.add_argument("synchronous")
    ap.add_argument("--rule", default="informative")
    ap.add_argument("--from", dest="start", type=int, default=5)
    a = ap.parse_args(argv)
    with open(a.realtime) as f, open(a.synchronous) as g:
        text, out = realtime_comparison(json.load(f), json.load(g), a.rule, a.start)
    print(text)
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
