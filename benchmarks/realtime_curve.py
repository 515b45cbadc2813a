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

import numpy as np

from torchgpvi._bench import table
from torchgpvi.evaluation import PENDULUM_OPTIMUM

WITHIN = 1.10


def realtime_errors(data: dict) -> np.ndarray:
    """``seeds x episodes`` eval errors of a ``realtime.py`` results file."""
    rows = data["rows"]
    seeds = sorted({r["seed"] for r in rows})
    episodes = max(r["episode"] for r in rows)
    out = np.full((len(seeds), episodes), np.nan)
    for r in rows:
        out[seeds.index(r["seed"]), r["episode"] - 1] = r["eval_error"]
    return out


def sync_errors(data: dict, rule: str) -> np.ndarray:
    """``seeds x episodes`` eval errors of an ``eviction.py`` or ``learning_curve.py`` file."""
    if "errors" in data:  # eviction.py: errors[rule][seed][episode]
        return np.asarray(data["errors"][rule], dtype=float)
    runs = data["runs"]  # learning_curve.py: per seed, one record per episode
    return np.asarray([[ep["eval_error"] for ep in run] for run in runs], dtype=float)


def per_episode(err: np.ndarray) -> list[dict]:
    """Median ratio, quartiles and seeds within 1.10x per episode (columns of ``err``)."""
    out = []
    for e in err.T:
        e = e[np.isfinite(e)]
        r = e / PENDULUM_OPTIMUM
        out.append(
            {
                "median_ratio": float(np.median(r)),
                "q25": float(np.percentile(r, 25)),
                "q75": float(np.percentile(r, 75)),
                "within": int((r <= WITHIN).sum()),
                "seeds": int(r.size),
            }
        )
    return out


def summary(err: np.ndarray, start: int) -> dict:
    """From episode ``start`` on: episodes with median within 1.10x, fraction of seed-episodes."""
    tail = err[:, start - 1 :] / PENDULUM_OPTIMUM
    med = np.nanmedian(tail, axis=0)
    finite = tail[np.isfinite(tail)]
    return {
        "episodes": int(tail.shape[1]),
        "median_within": int((med <= WITHIN).sum()),
        "worst_median": float(med.max()),
        "fraction_within": float((finite <= WITHIN).mean()),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("realtime")
    ap.add_argument("synchronous")
    ap.add_argument("--rule", default="informative")
    ap.add_argument("--from", dest="start", type=int, default=5)
    a = ap.parse_args(argv)
    rt = realtime_errors(json.load(open(a.realtime)))
    sy = sync_errors(json.load(open(a.synchronous)), a.rule)
    prt, psy = per_episode(rt), per_episode(sy)
    rows = []
    for ep in range(max(len(prt), len(psy))):
        cells: list[object] = [ep + 1]
        for p in (prt, psy):
            if ep < len(p):
                x = p[ep]
                cells += [
                    f"{x['median_ratio']:.3f}",
                    f"{x['q25']:.3f}-{x['q75']:.3f}",
                    f"{x['within']}/{x['seeds']}",
                ]
            else:
                cells += ["", "", ""]
        rows.append(cells)
    heads = ["ep", "real-time median", "quartiles", "within 1.10"]
    print(table([*heads, "synchronous median", "quartiles", "within 1.10"], rows))
    out = {"realtime": summary(rt, a.start), "synchronous": summary(sy, a.start)}
    for name, s in out.items():
        print(
            f"{name}, episodes {a.start}-{a.start + s['episodes'] - 1}: median within 1.10x in "
            f"{s['median_within']} of {s['episodes']} episodes (worst {s['worst_median']:.3f}x); "
            f"seed-episodes within 1.10x: {100 * s['fraction_within']:.0f} %"
        )
    common = min(rt.shape[1], sy.shape[1])
    if common >= a.start:
        both = {k: summary(e[:, :common], a.start) for k, e in (("realtime", rt), ("sync", sy))}
        print(
            f"episodes {a.start}-{common}, both: seed-episodes within 1.10x "
            f"{100 * both['realtime']['fraction_within']:.0f} % real-time, "
            f"{100 * both['sync']['fraction_within']:.0f} % synchronous"
        )
        out["common"] = both
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
