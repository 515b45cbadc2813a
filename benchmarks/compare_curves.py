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

import numpy as np

from torchgpvi._bench import table
from torchgpvi.evaluation import PENDULUM_OPTIMUM as OPTIMUM
from torchgpvi.statistics import curve_figures


def row(path: str) -> dict[str, object]:
    """The figures of one results file."""
    with open(path) as f:
        data = json.load(f)
    runs = data["runs"]
    errors = np.array([[r["eval_error"] for r in run] for run in runs], float)
    total = np.array([r["total_steps"] for r in runs[0]])
    fig = curve_figures(errors / data.get("optimum", OPTIMUM), total)
    args = data.get("args", {})
    first = args.get("first_seed", 0)
    return {
        "file": path,
        "seeds": f"{first}-{first + errors.shape[0] - 1}",
        "settings": " ".join(args.get("set", [])) or "preset",
        "episodes": errors.shape[1],
        **fig,
    }


def main(argv: list[str] | None = None) -> list[dict[str, object]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    a = ap.parse_args(argv)
    rows = [row(p) for p in a.files]

    def fmt(v: object, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    print(
        table(
            [
                "settings",
                "seeds",
                "ep 3",
                "ep 5",
                "last",
                "within 1.10x, ep 3+",
                "median <= 1.10x from",
                "transitions to 1.05x",
            ],
            [
                [
                    r["settings"],
                    r["seeds"],
                    f"{r['median'][2]:.3f}",
                    f"{r['median'][4]:.3f}",
                    f"{r['median'][-1]:.3f}",
                    f"{100 * r['within_110_from_3']:.0f} %",
                    fmt(r["median_within_110_from"], "d"),
                    fmt(r["transitions_to_105"], "d"),
                ]
                for r in rows
            ],
        )
    )
    return rows


if __name__ == "__main__":
    main()
