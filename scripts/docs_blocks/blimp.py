"""The blimp's blocks (Fig. 3, Fig. 4, the mass-change table)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .files import current_files, load, span

__all__ = ["BLOCKS", "blimp_figures"]


def _blimp_mass_change(root: Path) -> str:
    """The Fig. 4 table over seeds (``torchgpvi train blimp --table`` of the ``blimp`` part)."""
    from torchgpvi.experiments.blimp import adaptation_table

    (rel,) = current_files(root, "blimp")
    body = adaptation_table(load(root, rel))
    return f"`torchgpvi train blimp --table {rel}` prints:\n\n{body}\n"


def blimp_figures(data: dict) -> dict[str, object]:
    """The headline figures of a ``torchgpvi train blimp --results`` file: the learning flight
    (``steady_state_error_m`` median, ``within_0.1``: seeds with a steady-state error of at
    most 0.1 m, the DP baseline's median, the support sizes and value-update times over
    seeds) and per Fig. 4 flight the seeds that recovered and failed and the median error after
    the change; ``reproduced``: whether eq. 9 did what the paper's Fig. 4 shows against the
    frozen policy (the frozen flight fails on most seeds, and with eq. 9 more seeds recover
    and the median error after the change is lower)."""
    online = data["online"]["per_seed"]
    adapt = data["adaptation"]["per_seed"]
    n = len(online)
    from torchgpvi.experiments.blimp import recovery_key

    def recovered(name: str) -> int:
        return sum(p.get(recovery_key(name)) is not None for p in adapt)

    def after(name: str) -> float:
        return float(np.median([p["steady_after_m"][name] for p in adapt]))

    flights = [f for f in adapt[0]["steady_after_m"] if adapt[0]["steady_after_m"][f] is not None]
    fig = {
        "seeds": n,
        "steady_state_error_m": float(np.median([p["steady_state_error_m"] for p in online])),
        "within_0.1": sum(p["steady_state_error_m"] <= 0.1 for p in online),
        "dp_steady_state_error_m": float(
            np.median([p["baseline_steady_state_error_m"] for p in online])
        ),
        "n_dynamics": [min(p["n_dynamics"] for p in online), max(p["n_dynamics"] for p in online)],
        "n_value": [min(p["n_value"] for p in online), max(p["n_value"] for p in online)],
        "value_update_ms": [
            1e3 * min(p["value_update_s"] for p in online),
            1e3 * max(p["value_update_s"] for p in online),
        ],
        "mass_change_g": 1e3 * adapt[0]["mass_change_kg"],
        "change_time_s": adapt[0]["change_time_s"],
        "frozen_fails": sum(bool(p["frozen_fails"]) for p in adapt),
        "recovered": {f: recovered(f) for f in flights},
        "failed": {f: sum(bool(p["failed"][f]) for p in adapt) for f in flights},
        "after_m": {f: after(f) for f in flights},
    }
    fig["reproduced"] = bool(
        "projection" in flights
        and "frozen" in flights
        and 2 * fig["frozen_fails"] > n
        and fig["recovered"]["projection"] > fig["recovered"]["frozen"]
        and fig["after_m"]["projection"] < fig["after_m"]["frozen"]
    )
    return fig


def _paper_blimp(root: Path) -> str:
    """The blimp rows of "the paper's numbers next to ours", from the ``blimp`` part."""
    (rel,) = current_files(root, "blimp")
    f = blimp_figures(load(root, rel))
    n = f["seeds"]
    nd, nv, vu = f["n_dynamics"], f["n_value"], f["value_update_ms"]
    rec, after = f["recovered"], f["after_m"]
    label = {"projection": "with eq. 9", "no_projection": "without", "frozen": "frozen"}
    shown = [k for k in label if k in rec]
    change = (
        f"{'reproduced' if f['reproduced'] else 'not reproduced'}: at +{f['mass_change_g']:.0f} g "
        f"the frozen policy fails on {f['frozen_fails']} of {n} seeds; recovered (of {n}) "
        + ", ".join(f"{label[k]} {rec[k]}" for k in shown)
        + "; median steady-state error after the change "
        + " / ".join(f"{after[k]:.3f}" for k in shown)
        + " m ("
        + " / ".join(label[k] for k in shown)
        + "; the blimp section says why)"
    )
    rows = [
        (
            "blimp: dynamics support after learning",
            "69",
            f"{span(*nd)} (the preset's budget of 100, informative eviction)",
        ),
        ("blimp: value support", "100", f"{span(*nv)} (100 preloaded)"),
        (
            "one update of all ~100 value points",
            "0.25 s (2009 laptop)",
            f"{span(*vu, '.1f')} ms in the {n}-seed blimp run (about 100 x 41 x 100)",
        ),
        (
            "blimp: holds 2 m after learning online",
            "yes (Fig. 3, real blimp)",
            f"median steady-state error {f['steady_state_error_m']:.3f} m after the learning "
            f"flight (simulator; {f['within_0.1']} of {n} seeds within 0.1 m; DP "
            f"{f['dp_steady_state_error_m']:.3f} m)",
        ),
        (
            f"blimp: mass change at {f['change_time_s']:.0f} s",
            're-learns, "increases the throttle" (Fig. 4)',
            change,
        ),
    ]
    lines = ["| quantity | paper | ours |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + f"\n\n(The blimp rows: `{rel}`, `torchgpvi reproduce all`.)\n"


BLOCKS: dict[str, Callable[[Path], str]] = {
    "blimp-mass-change": _blimp_mass_change,
    "paper-blimp": _paper_blimp,
}
"""The blimp's block names -> renderers."""
