#!/usr/bin/env python
"""Is the real-time agent's cost flat? Episodes 6-10 against 96-100 of a ``realtime.py --json``
results file: mean act + observe, p99 latencies, sweep time, RSS, sizes, missed deadlines.

    python benchmarks/realtime_flat.py docs/data/realtime_seed0_100ep.json
"""

import json
import sys

import numpy as np

from torchgpvi.evaluation import PENDULUM_OPTIMUM

d = json.load(open(sys.argv[1] if len(sys.argv) > 1 else "docs/data/realtime_seed0_100ep.json"))
rows = {r["episode"]: r for r in d["rows"]}


def w(eps, key):
    return float(np.mean([rows[e][key] for e in eps]))


def lat(eps, key):
    return float(np.mean([np.mean(rows[e][key]) for e in eps]))


out = []
for label, eps in (("episodes 6-10", range(6, 11)), ("episodes 96-100", range(96, 101))):
    out.append(
        (
            label,
            lat(eps, "act_ms") + lat(eps, "observe_ms"),
            w(eps, "act_ms_p99"),
            w(eps, "observe_ms_p99"),
            w(eps, "sweep_ms"),
            w(eps, "rss_mb"),
            w(eps, "n_dynamics"),
            w(eps, "n_value"),
            sum(rows[e]["missed_deadlines"] for e in eps),
        )
    )
HEAD = ("window", "act+obs mean ms", "act p99", "obs p99", "sweep ms", "RSS MiB", "|D^d|", "|D^v|")
print(
    f"{HEAD[0]:16s} "
    + " ".join(f"{h:>15s}" if k == 1 else f"{h:>8s}" for k, h in enumerate(HEAD[1:], 1))
    + "   missed"
)
for o in out:
    nums = [f"{o[1]:15.2f}"] + [f"{x:8.2f}" for x in o[2:6]] + [f"{x:8.0f}" for x in o[6:8]]
    print(f"{o[0]:16s} " + " ".join(nums) + f" {o[8]:8d}")
a, b = out
print(
    f"ratio 96-100 / 6-10: step {b[1] / a[1]:.2f}, sweep {b[4] / a[4]:.2f}, RSS {b[5] / a[5]:.3f}"
)
print("overall:", json.dumps(d["overall"]))
e = np.array([rows[k]["eval_error"] for k in sorted(rows)])
ratio = np.median(e[4:]) / PENDULUM_OPTIMUM
within = int((e[4:] <= 1.10 * PENDULUM_OPTIMUM).sum())
print(
    f"eval error / optimum, episodes 5-100: median {ratio:.3f}, "
    f"within 1.10x: {within} of {e[4:].size}"
)
