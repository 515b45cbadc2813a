#!/usr/bin/env python
"""Is the real-time agent's cost flat? Episodes 6-10 against 96-100 of a ``realtime.py --json``
results file: mean act + observe, p99 latencies, sweep time, RSS, sizes, missed deadlines
(:func:`scripts.docs_blocks.realtime_flat_text`, which ``docs/performance.md``
renders from the same file).

    python benchmarks/realtime_flat.py docs/data/realtime_seed0_100ep_issue25.json
"""

import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the checkout's root on sys.path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.docs_blocks.timing import REALTIME_FLAT, realtime_flat_text

if __name__ == "__main__":
    with open(sys.argv[1] if len(sys.argv) > 1 else REALTIME_FLAT) as fh:
        print(realtime_flat_text(json.load(fh)))
