"""Render the tables of ``benchmarks/contraction.py``'s results files (markdown-ready text).

    python benchmarks/contraction_table.py docs/data/contraction_rho_pendulum.json \\
        docs/data/contraction_rho_blimp.json
"""

from __future__ import annotations

import json
import sys

import numpy as np


def _fmt(values: list[float]) -> str:
    a = np.asarray(values, dtype=float)
    return f"{a.min():.3f}-{a.max():.3f}" if a.size else "-"


def pendulum(data: dict) -> list[str]:
    out = [
        "system    form      seed  rho after each episode (min-max)  episodes rho > 1  "
        "sweeps clipped  divergences  eval error, last episode",
        "--------  --------  ----  --------------------------------  ----------------  "
        "--------------  -----------  ------------------------",
    ]
    for r in data["runs"]:
        rho = r["rho_by_episode"]
        out.append(
            f"pendulum  {r['form']:<8}  {r['seed']:>4}  {_fmt(rho):>32}  "
            f"{sum(x > 1 for x in rho):>7} of {len(rho):<6}  "
            f"{r['clipped_sweeps_by_episode'][-1]:>6} of {r['sweeps']:<5}  "
            f"{r['divergences_by_episode'][-1]:>11}  {r['eval_error_by_episode'][-1]:>24.1f}"
        )
    return out


def blimp(data: dict) -> list[str]:
    out = [
        "system  form      seed  rho (learned, 300 s)  sweeps clipped  max target  "
        "steady-state error (m)  greedy error (m)",
        "------  --------  ----  --------------------  --------------  ----------  "
        "----------------------  ----------------",
    ]
    for r in data["runs"]:
        out.append(
            f"blimp   {r['form']:<8}  {r['seed']:>4}  {r['rho_learned']:>20.3f}  "
            f"{r['clipped_sweeps']:>6} of {r['sweeps']:<5}  {r['value_target_max']:>10.3g}  "
            f"{r['steady_state_error_m']:>22.3f}  {r['greedy_eval_error_m']:>16.3f}"
        )
    return out


def main(paths: list[str]) -> None:
    for p in paths:
        with open(p) as f:
            data = json.load(f)
        lines = pendulum(data) if data["system"] == "pendulum" else blimp(data)
        print("\n".join(lines))
        print()


if __name__ == "__main__":
    main(sys.argv[1:])
