#!/usr/bin/env python
"""Is the real-time agent's cost flat? Episodes 6-10 against 96-100 of a ``realtime.py --json``
results file: mean act + observe, p99 latencies, sweep time, RSS, sizes, missed deadlines
(:func:`torchgpvi.experiments.doc_blocks.realtime_flat_text`, which ``docs/performance.md``
renders from the same file).

    python benchmarks/realtime_flat.py docs/data/realtime_seed0_100ep_issue25.json
"""

import json
import sys

from torchgpvi.experiments.doc_blocks import REALTIME_FLAT, realtime_flat_text

if __name__ == "__main__":
    with open(sys.argv[1] if len(sys.argv) > 1 else REALTIME_FLAT) as fh:
        print(realtime_flat_text(json.load(fh)))
