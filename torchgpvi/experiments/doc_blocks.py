"""Numbers in the README and the docs, rendered from the results files (never typed by hand).

A document marks each generated block::

    <!-- results:NAME:start -->
    ... (rewritten by scripts/render_docs.py) ...
    <!-- results:NAME:end -->

:data:`BLOCKS` maps ``NAME`` to the function that renders it from the results files under
``docs/data/`` (paths relative to the repository root). :func:`sync` rewrites every marked
block of the given documents, or (``check=True``) only reports the stale ones, which is what the
test suite does: a results file regenerated at a new default without re-rendering the docs
fails the tests, so no stale number survives a moved default.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from torchgpvi._bench import table
from torchgpvi.errors import InputValidationError
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.statistics import curve_figures

__all__ = [
    "BLOCKS",
    "CURRENT",
    "DOCUMENTS",
    "blimp_figures",
    "current_files",
    "curve_errors",
    "curve_row",
    "curve_summary",
    "curves_table",
    "gpdp_report",
    "headline",
    "realtime_comparison",
    "render_block",
    "render_text",
    "sync",
]

DOCUMENTS = ("README.md", "docs/performance.md", "docs/experiments.md", "docs/history.md")
"""The documents :func:`sync` looks at by default (relative to the repository root)."""

_BLOCK = re.compile(
    r"(<!-- results:(?P<name>[a-z0-9-]+):start -->\n)(?P<body>.*?)(<!-- results:(?P=name):end -->)",
    re.S,
)


def _load(root: Path, rel: str) -> dict:
    with open(root / rel) as fh:
        return json.load(fh)


CURRENT = "docs/data/current"
"""Where ``torchgpvi reproduce all`` writes the results at the current defaults (its
``index.json`` names each part's files)."""


def current_files(root: Path, part: str) -> list[str]:
    """The results files (relative to ``root``) of one part of ``torchgpvi reproduce all``,
    from ``docs/data/current/index.json``.

    Raises:
        InputValidationError: naming the part, if the index or the part is missing.
    """
    path = root / CURRENT / "index.json"
    if not path.exists():
        raise InputValidationError(f"part: {path} is missing; run `torchgpvi reproduce all`")
    parts = _load(root, f"{CURRENT}/index.json").get("parts", {})
    if part not in parts:
        raise InputValidationError(
            f"part: {part!r} is not in {path}; run `torchgpvi reproduce all --parts {part}`"
        )
    return [f"{CURRENT}/{f}" for f in parts[part]["files"] if f.endswith(".json")]


def _current(root: Path, part: str, index: int = 0) -> dict:
    return _load(root, current_files(root, part)[index])


def curve_row(data: dict) -> dict[str, object]:
    """The figures of one ``benchmarks/learning_curve.py --json`` results file: ``seeds``
    (``"0-9"``), ``settings`` (its ``--set`` overrides, or ``"preset"``), ``episodes`` and
    :func:`~torchgpvi.statistics.curve_figures` of its error ratios."""
    runs = data["runs"]
    errors = np.array([[r["eval_error"] for r in run] for run in runs], float)
    total = np.array([r["total_steps"] for r in runs[0]])
    fig = curve_figures(errors / data.get("optimum", PENDULUM_OPTIMUM), total)
    args = data.get("args", {})
    first = args.get("first_seed", 0)
    return {
        "seeds": f"{first}-{first + errors.shape[0] - 1}",
        "n_seeds": errors.shape[0],
        "settings": " ".join(args.get("set", [])) or "preset",
        "episodes": errors.shape[1],
        **fig,
    }


def _sci(x: float) -> str:
    """``1e-06`` -> ``1e-6``."""
    return f"{x:.0e}".replace("e-0", "e-").replace("e+0", "e")


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def curves_table(rows: Sequence[tuple[str, dict[str, object]]]) -> str:
    """``(label, curve_row)`` pairs as the comparison table of ``benchmarks/compare_curves.py``."""
    return table(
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
                label,
                r["seeds"],
                f"{r['median'][2]:.3f}",
                f"{r['median'][4]:.3f}",
                f"{r['median'][-1]:.3f}",
                f"{100 * r['within_110_from_3']:.0f} %",
                _fmt(r["median_within_110_from"], "d"),
                _fmt(r["transitions_to_105"], "d"),
            ]
            for label, r in rows
        ],
    )


# ------------------------------------------------------------------ the blocks
def _readme_status(root: Path) -> str:
    """The README's status sentence: the default agent's curve on seeds 0-9 and 10-19."""
    own = curve_row(_current(root, "curves", 0))
    held = curve_row(_current(root, "curves", 1))

    def span(r: dict[str, object]) -> str:
        m = np.asarray(r["median"])[4:]
        return f"{m.min():.2f}-{m.max():.2f} x"

    def within(r: dict[str, object]) -> int:
        return int((np.asarray(r["median"])[4:] <= 1.10).sum())

    n = len(np.asarray(own["median"])[4:])
    e3 = sorted(float(np.asarray(r["median"])[2]) for r in (own, held))
    return (
        f"Over {own['n_seeds']} seeds the (deterministic) agent's median evaluation error from "
        "the fifth "
        f"episode on is {span(own)} the optimum (seeds {own['seeds']}; {span(held)} on the "
        f"held-out seeds {held['seeds']}), within the paper's 1.10 x in {within(own)} "
        f"({within(held)}) of those {n} episodes; it balances later than the paper's \"after "
        f'episode 2" (median {e3[0]:.2f}-{e3[1]:.2f} x at episode 3). These are '
        f"`{'` and `'.join(current_files(root, 'curves'))}` (the defaults, written by "
        "`torchgpvi reproduce all`), rendered by `scripts/render_docs.py`.\n"
    )


def gpdp_report(runs: Sequence[dict], opt: float) -> str:
    """``benchmarks/gpdp.py``'s table (one row per GPDP run, as in its results file) and the
    median and quartiles over the runs (``numpy.percentile``, linear)."""
    errors = np.array([r["eval_error"] for r in runs])
    q25, med, q75 = np.percentile(errors, [25, 50, 75])
    conv = [r for r in runs if r["converged"]]
    cmed = float(np.median([r["eval_error"] for r in conv])) if conv else float("nan")
    body = table(
        ["seed", "error", "x optimum", "sweeps", "converged", "bound", "s"],
        [
            [
                r["seed"],
                f"{r['eval_error']:.1f}",
                f"{r['eval_error'] / opt:.3f}",
                r["sweeps"],
                "yes" if r["converged"] else "no",
                f"{r['error_bound']:.1e}",
                f"{r['seconds']:.0f}",
            ]
            for r in runs
        ],
    )
    return (
        f"{body}\n\nmedian {med:.1f} ({med / opt:.3f} x the optimum {opt:.1f}), "
        f"quartiles {q25:.1f} .. {q75:.1f} ({q25 / opt:.3f} .. {q75 / opt:.3f} x); "
        f"{len(conv)} of {len(runs)} converged (their median {cmed / opt:.3f} x)"
    )


def _gpdp_converged(root: Path) -> str:
    """The converged GPDP at the current defaults (``torchgpvi reproduce all``)."""
    data = _current(root, "gpdp")
    return f"```text\n{gpdp_report(data['runs'], data['summary']['optimum'])}\n```\n"


def _sweep_tolerance_curves(root: Path) -> str:
    """The learning curves of one sweep per transition against sweeping to a tolerance."""
    rows = [
        ("one sweep per transition (the default)", "docs/data/exploration/eps0.1.json"),
        ("to 1e-3, at most 20, no guard", "docs/data/converged/tol1e-3_limit20_unguarded.json"),
        ("to 1e-3, at most 20, guard", "docs/data/converged/tol1e-3_limit20_guarded.json"),
    ]
    body = curves_table([(label, curve_row(_load(root, rel))) for label, rel in rows])
    return f"```text\n{body}\n```\n"


VALUE_UNTIL = (
    ("GP^v refitted in every round", "docs/data/value_until/refit.json"),
    ("GP^v fixed after 200 transitions", "docs/data/value_until/until200.json"),
    ("GP^v fixed after 300 transitions (the default)", "docs/data/value_until/until300.json"),
    ("GP^v refitted in every round", "docs/data/value_until/held_refit.json"),
    ("GP^v fixed after 200 transitions", "docs/data/value_until/held_until200.json"),
    ("GP^v fixed after 300 transitions (the default)", "docs/data/value_until/held_until300.json"),
)
"""The synchronous 20-episode curves with and without ``value_train_until``
(``benchmarks/learning_curve.py --episodes 20``)."""


def _value_until_curves(root: Path) -> str:
    """The 20-episode curves of :data:`VALUE_UNTIL` (``benchmarks/compare_curves.py``)."""
    body = curves_table([(label, curve_row(_load(root, rel))) for label, rel in VALUE_UNTIL])
    return f"```text\n{body}\n```\n"


EXPLORATION = (
    "eps0.1",
    "held_eps0.1",
    "eps0.03",
    "held_eps0.03",
    "eps0.0",
    "bonus3",
    "bonus30",
    "bonus100",
    "held_bonus100",
    "eps0.03_bonus3",
    "eps0.03_bonus30",
)
"""The exploration runs of ``docs/data/exploration/`` (issue "Learn in three episodes",
part 4), in the order of the comparison table."""


def _exploration_curves(root: Path) -> str:
    """The exploration comparison (``benchmarks/compare_curves.py`` of :data:`EXPLORATION`)."""
    rows = []
    for name in EXPLORATION:
        r = curve_row(_load(root, f"docs/data/exploration/{name}.json"))
        rows.append((r["settings"], r))
    return f"```text\n{curves_table(rows)}\n```\n"


def _paper_pendulum(root: Path) -> str:
    """The pendulum rows of "the paper's numbers next to ours": the default agent's curve
    (seeds 0-9) and the converged GPDP."""
    curve = _current(root, "curves")
    curve_file = current_files(root, "curves")[0]
    gpdp_file = current_files(root, "gpdp")[0]
    opt = curve.get("optimum", PENDULUM_OPTIMUM)
    runs = curve["runs"]
    errors = np.array([[r["eval_error"] for r in run] for run in runs], float)
    ratios = errors / opt
    n_seeds, n_eps = errors.shape
    med = np.median(errors, axis=0)
    pooled = float(np.median(errors[:, 4:]))
    gpdp = _current(root, "gpdp")
    g_err = np.array([r["eval_error"] for r in gpdp["runs"]])
    g_q25, g_med, g_q75 = np.percentile(g_err, [25, 50, 75])
    g_conv = sum(r["converged"] for r in gpdp["runs"])
    below = int((med[4:] < g_med).sum())
    balanced = [int((ratios[:, k] <= 1.25).sum()) for k in range(n_eps)]
    at5 = [run[4] for run in runs]
    n_v = float(np.median([r["n_value"] for r in at5]))
    n_d = float(np.median([r["n_dynamics"] for r in at5]))
    bal = ", ".join(f"{b} after episode {k + 1}" for k, b in enumerate(balanced) if 2 <= k <= 5)
    rows = [
        (
            "pendulum: optimal evaluation error (DP on the true model)",
            "111.9",
            f"{opt:.3f} (`solve_dp`, grid-converged)",
        ),
        (
            "pendulum: GPDP (400 random states)",
            '"reached after the 5th episode" (Fig. 1, no number)',
            f"{g_med:.1f} ({g_med / opt:.3f} x; quartiles {g_q25 / opt:.3f}-{g_q75 / opt:.3f} x),"
            f" {len(g_err)} seeds, {g_conv} converged to {_sci(gpdp['settings']['tol'])} per sweep "
            f"(`{gpdp_file}`)",
        ),
        (
            "pendulum: online, from episode 5",
            "same as GPDP",
            f"{pooled:.1f} pooled over episodes 5-{n_eps} ({pooled / opt:.3f} x), {n_seeds} seeds, "
            f"the preset; per-episode medians {med[4:].min() / opt:.2f}-{med[4:].max() / opt:.2f}"
            f" x, {below} of {n_eps - 4} below GPDP's {g_med:.1f}",
        ),
        (
            "pendulum: first balancing evaluation run",
            "after episode 2 (Fig. 2)",
            f"seeds within 1.25 x of the optimum, of {n_seeds}: {bal}",
        ),
        (
            "pendulum: support sets after 5 episodes",
            "110 value, 140 dynamics (`nu = 0.5`)",
            f"the preset (`nu = 0.2`, budgets 250 / 150): {n_v:.0f} value (200 preloaded), "
            f"{n_d:.0f} dynamics (medians)",
        ),
    ]
    lines = ["| quantity | paper | ours |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return (
        "\n".join(lines) + f"\n\n(The online rows: `{curve_file}`, the default agent, "
        "written by `torchgpvi reproduce all`.)\n"
    )


def _reproduce_pendulum(root: Path) -> str:
    """The tables ``torchgpvi reproduce pendulum`` printed, from its ``summary.json`` (the
    ``pendulum-figures`` part of ``torchgpvi reproduce all``)."""
    from torchgpvi.experiments import pendulum as ex

    data = _current(root, "pendulum-figures")
    opt = float(data["optimum"])
    summaries, gpdp = ex.summaries_from_results(data)
    parts = [f"DP optimum: {opt:.3f}"]
    for s in summaries:
        m5 = data["settings"][s.setting]["median_from_episode_5"]
        head = (
            f"pendulum learning curve: {s.n_seeds} seeds, {s.setting}; "
            f"median from episode 5: " + ("n/a" if m5 is None else f"{m5 / opt:.3f} x")
        )
        parts.append(f"{head}\n{ex.format_curve_table(s)}")
    if gpdp is not None:
        parts.append(f"GPDP over {len(gpdp.runs)} seeds:\n{ex.format_gpdp_table(gpdp, opt)}")
    return "```text\n" + "\n\n".join(parts) + "\n```\n"


def curve_summary(data: dict):
    """The :class:`~torchgpvi.experiments.pendulum_curves.CurveSummary` of a learning-curve
    results file (``benchmarks/learning_curve.py --json``, the ``curves`` part)."""
    from torchgpvi.experiments.pendulum_curves import summarize_arrays

    runs = data["runs"]

    def field(name: str) -> np.ndarray:
        return np.array([[r[name] for r in run] for run in runs], float)

    return summarize_arrays(
        " ".join(data.get("args", {}).get("set", [])) or "preset",
        field("eval_error"),
        field("n_dynamics"),
        field("n_value"),
        field("mean_step_ms"),
        float(data.get("optimum", PENDULUM_OPTIMUM)),
    )


def _default_curves(root: Path) -> str:
    """The default agent's learning curves on its seeds and the held-out ones (the ``curves``
    part): per episode the table of ``benchmarks/learning_curve.py``, then the figures the
    issues ask for (:func:`~torchgpvi.statistics.curve_figures`)."""
    from torchgpvi.experiments.pendulum import format_curve_table

    parts = []
    for rel in current_files(root, "curves"):
        data = _load(root, rel)
        row = curve_row(data)
        s = curve_summary(data)
        med5 = float(np.median(np.asarray(row["median"])[4:])) if s.episodes.size >= 5 else None
        parts.append(
            f"seeds {row['seeds']} (`{rel}`), optimum {s.optimum:.3f}:\n"
            f"{format_curve_table(s)}\n"
            f"seed-episodes within 1.10x over episodes 3-{row['episodes']}: "
            f"{100 * row['within_110_from_3']:.0f} %; median within 1.10x from episode "
            f"{_fmt(row['median_within_110_from'], 'd')}; transitions until the median is within "
            f"1.05x: {_fmt(row['transitions_to_105'], 'd')}"
            + ("" if med5 is None else f"; median of the episode medians from 5: {med5:.3f}x")
        )
    return "```text\n" + "\n\n".join(parts) + "\n```\n"


_WITHIN = 1.10


def _realtime_errors(data: dict) -> np.ndarray:
    """``seeds x episodes`` eval errors of a ``benchmarks/realtime.py`` results file."""
    rows = data["rows"]
    seeds = sorted({r["seed"] for r in rows})
    episodes = max(r["episode"] for r in rows)
    out = np.full((len(seeds), episodes), np.nan)
    for r in rows:
        out[seeds.index(r["seed"]), r["episode"] - 1] = r["eval_error"]
    return out


def _sync_errors(data: dict, rule: str) -> np.ndarray:
    """``seeds x episodes`` eval errors of an ``eviction.py`` or ``learning_curve.py`` file."""
    if "errors" in data:  # eviction.py: errors[rule][seed][episode]
        return np.asarray(data["errors"][rule], dtype=float)
    runs = data["runs"]  # learning_curve.py: per seed, one record per episode
    return np.asarray([[ep["eval_error"] for ep in run] for run in runs], dtype=float)


def curve_errors(data: dict, rule: str = "informative") -> np.ndarray:
    """``seed-runs x episodes`` eval errors of a learning-curve results file: the rows of
    ``benchmarks/realtime.py --json``, the runs of ``benchmarks/learning_curve.py --json`` or
    ``rule``'s column of ``benchmarks/eviction.py --json``."""
    return _realtime_errors(data) if "rows" in data else _sync_errors(data, rule)


def _per_episode(err: np.ndarray) -> list[dict]:
    """Median ratio, quartiles and seeds within 1.10x per episode (columns of ``err``)."""
    out = []
    for e in err.T:
        r = e[np.isfinite(e)] / PENDULUM_OPTIMUM
        out.append(
            {
                "median_ratio": float(np.median(r)),
                "q25": float(np.percentile(r, 25)),
                "q75": float(np.percentile(r, 75)),
                "within": int((r <= _WITHIN).sum()),
                "seeds": int(r.size),
            }
        )
    return out


def _from_episode(err: np.ndarray, start: int) -> dict:
    """From episode ``start`` on: episodes with median within 1.10x, fraction of seed-episodes."""
    tail = err[:, start - 1 :] / PENDULUM_OPTIMUM
    med = np.nanmedian(tail, axis=0)
    finite = tail[np.isfinite(tail)]
    return {
        "episodes": int(tail.shape[1]),
        "median_within": int((med <= _WITHIN).sum()),
        "worst_median": float(med.max()),
        "fraction_within": float((finite <= _WITHIN).mean()),
    }


def realtime_comparison(
    realtime: dict, synchronous: dict, rule: str = "informative", start: int = 5
) -> tuple[str, dict]:
    """The real-time learning curve beside the synchronous one (``benchmarks/realtime_curve.py``).

    Args:
        realtime: a ``benchmarks/realtime.py --json`` file (its ``rows``).
        synchronous: a ``benchmarks/eviction.py --json`` file (``rule`` picks its column) or a
            ``benchmarks/learning_curve.py --json`` file.
        rule: the eviction column.
        start: the first episode of the summary lines.

    Returns:
        ``(text, figures)``: the per-episode table (median ratio to the optimum, quartiles,
        seeds within 1.10x) and the summary lines; ``figures`` holds ``realtime`` and
        ``synchronous`` (episodes with the median within 1.10x from ``start``, the worst such
        median, the fraction of seed-episodes within 1.10x) and, where both reach ``start``,
        ``common`` (the same over the episodes both have).
    """
    rt, sy = _realtime_errors(realtime), _sync_errors(synchronous, rule)
    prt, psy = _per_episode(rt), _per_episode(sy)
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
    lines = [table([*heads, "synchronous median", "quartiles", "within 1.10"], rows)]
    out: dict = {"realtime": _from_episode(rt, start), "synchronous": _from_episode(sy, start)}
    for name, f in out.items():
        lines.append(
            f"{name}, episodes {start}-{start + f['episodes'] - 1}: median within 1.10x in "
            f"{f['median_within']} of {f['episodes']} episodes (worst {f['worst_median']:.3f}x); "
            f"seed-episodes within 1.10x: {100 * f['fraction_within']:.0f} %"
        )
    common = min(rt.shape[1], sy.shape[1])
    if common >= start:
        both = {k: _from_episode(e[:, :common], start) for k, e in (("realtime", rt), ("sync", sy))}
        lines.append(
            f"episodes {start}-{common}, both: seed-episodes within 1.10x "
            f"{100 * both['realtime']['fraction_within']:.0f} % real-time, "
            f"{100 * both['sync']['fraction_within']:.0f} % synchronous"
        )
        out["common"] = both
    return "\n".join(lines), out


REALTIME_CURVE = "docs/data/realtime_10seeds_20ep_default_rerun.json"
"""The real-time curve of the current defaults (``benchmarks/realtime.py --seeds 10 --episodes
20``; timing-dependent, so not a part of ``torchgpvi reproduce all``)."""


SYNC_CURVE = "docs/data/value_until/until300.json"
"""The synchronous 20-episode curve of seeds 0-9 at the current defaults
(``benchmarks/learning_curve.py --episodes 20 --set value_train_until=300``; the ``curves``
part of ``torchgpvi reproduce all`` runs 10 episodes)."""


def _realtime_curve(root: Path) -> str:
    """The real-time learning curve (:data:`REALTIME_CURVE`) beside the synchronous one of
    the same seeds over the same 20 episodes (:data:`SYNC_CURVE`)."""
    text, _ = realtime_comparison(_load(root, REALTIME_CURVE), _load(root, SYNC_CURVE))
    return (
        f"`python benchmarks/realtime_curve.py {REALTIME_CURVE} {SYNC_CURVE}`:"
        f"\n\n```text\n{text}\n```\n"
    )


REALTIME_CURVE_HELD = "docs/data/realtime_10seeds_20ep_seeds10-19.json"
"""The real-time curve of the current defaults on the held-out seeds 10-19
(``benchmarks/realtime.py --seeds 10 --first-seed 10 --episodes 20``)."""

SYNC_CURVE_HELD = "docs/data/value_until/held_until300.json"
"""The synchronous 20-episode curve of the same seeds at the same defaults
(``benchmarks/learning_curve.py --first-seed 10 --episodes 20 --set value_train_until=300``;
the ``curves`` part of ``torchgpvi reproduce all`` runs 10 episodes)."""


def _realtime_curve_held(root: Path) -> str:
    """:data:`REALTIME_CURVE_HELD` beside :data:`SYNC_CURVE_HELD`, over 20 episodes."""
    text, _ = realtime_comparison(_load(root, REALTIME_CURVE_HELD), _load(root, SYNC_CURVE_HELD))
    return (
        f"`python benchmarks/realtime_curve.py {REALTIME_CURVE_HELD} {SYNC_CURVE_HELD}`:"
        f"\n\n```text\n{text}\n```\n"
    )


def _blimp_mass_change(root: Path) -> str:
    """The Fig. 4 table over seeds (``torchgpvi train blimp --table`` of the ``blimp`` part)."""
    from torchgpvi.experiments.blimp import adaptation_table

    (rel,) = current_files(root, "blimp")
    body = adaptation_table(_load(root, rel))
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


def _span(lo: float, hi: float, spec: str = ".0f") -> str:
    """``lo-hi``, or one number where they agree in the format shown."""
    a, b = format(lo, spec), format(hi, spec)
    return a if a == b else f"{a}-{b}"


def _paper_blimp(root: Path) -> str:
    """The blimp rows of "the paper's numbers next to ours", from the ``blimp`` part."""
    (rel,) = current_files(root, "blimp")
    f = blimp_figures(_load(root, rel))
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
            f"{_span(*nd)} (the preset's budget of 100, informative eviction)",
        ),
        ("blimp: value support", "100", f"{_span(*nv)} (100 preloaded)"),
        (
            "one update of all ~100 value points",
            "0.25 s (2009 laptop)",
            f"{_span(*vu, '.1f')} ms in the {n}-seed blimp run (about 100 x 41 x 100)",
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


def headline(root: str | Path = ".") -> dict[str, object]:
    """The headline figures of whichever parts of ``torchgpvi reproduce all`` have results
    under ``root`` (what its ``index.json`` records): per learning curve :func:`curve_row`,
    GPDP's median and quartiles as multiples of the optimum, Fig. 1's medians from episode 5
    and :func:`blimp_figures`."""
    root = Path(root)
    index = _load(root, f"{CURRENT}/index.json") if (root / CURRENT / "index.json").exists() else {}
    parts = index.get("parts", {})
    out: dict[str, object] = {}
    if "curves" in parts:
        out["curves"] = [curve_row(_load(root, rel)) for rel in current_files(root, "curves")]
    if "gpdp" in parts:
        g = _current(root, "gpdp")["summary"]
        opt = g["optimum"]
        out["gpdp"] = {
            "median": g["median"] / opt,
            "q25": g["q25"] / opt,
            "q75": g["q75"] / opt,
            "converged": g["converged"],
        }
    if "pendulum-figures" in parts:
        data = _current(root, "pendulum-figures")
        opt = float(data["optimum"])
        out["pendulum-figures"] = {
            k: None if v["median_from_episode_5"] is None else v["median_from_episode_5"] / opt
            for k, v in data["settings"].items()
        }
    if "blimp" in parts:
        out["blimp"] = blimp_figures(_current(root, "blimp"))
    return _plain(out)


def _plain(obj: object) -> object:
    """``obj`` with numpy arrays and scalars as lists and Python numbers (JSON-ready)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _fig2_runs(root: Path) -> str:
    """Which of Fig. 2's evaluation runs balanced (the ``pendulum-figures`` part's ``fig2``)."""
    from torchgpvi.experiments.pendulum_curves import BALANCED_FACTOR

    data = _current(root, "pendulum-figures")
    opt = float(data["optimum"])
    fig2 = data["fig2"]
    errors = [float(e) for e in fig2["errors"]]
    good = [k + 1 for k, e in enumerate(errors) if e <= BALANCED_FACTOR * opt]
    bad = [(k + 1, e) for k, e in enumerate(errors) if e > BALANCED_FACTOR * opt]
    eps = ", ".join(map(str, good)) or "none"
    rest = ", ".join(f"{k} ({e:.0f})" for k, e in bad) or "none"
    return (
        f"Fig. 2 is `{fig2['setting']}`, seed {fig2['seed']}: within {BALANCED_FACTOR} x of the "
        f"optimum after episodes {eps}; not balanced after episodes {rest}.\n"
    )


def _sweep_floor(root: Path) -> str:
    """``benchmarks/sweep_floor.py``'s table from ``docs/data/sweep_floor.json``."""
    data = _load(root, "docs/data/sweep_floor.json")
    fig, m = data["figures"], data["machine"]
    u = fig["unit_ns"]
    rows = [
        [
            name,
            c["size"],
            f"{c['terms'] / 1e6:.2f} M",
            f"{100 * c['kept'] / c['terms']:.1f} %",
            f"{c['exp_floor_ms']:.2f}",
            f"{c['floor_ms']:.2f}",
            "-" if c["target_ms"] is None else f"{c['target_ms']:g}",
        ]
        for name, c in fig["cases"].items()
    ]
    heads = ["sweep", "size", "terms", "kept", "exp floor ms", "floor ms", "target ms"]
    return (
        f"```text\ncommit {m.get('commit')}, {m.get('date')}, torch {m.get('torch')}, "
        f"{m.get('torch_threads')} thread; per float64 term in cache: exp {u['exp']:.3f} ns, "
        f"exponent product {u['product']:.3f} ns, matrix-vector {u['matvec']:.3f} ns\n"
        f"{table(heads, rows)}\n```\n"
    )


def realtime_flat_text(data: dict) -> str:
    """``benchmarks/realtime_flat.py``'s report of a ``benchmarks/realtime.py --json`` file of
    one seed over at least 100 episodes: episodes 6-10 against 96-100 (mean act + observe, p99
    latencies, sweep time, RSS, sizes, missed deadlines), the ratios, the whole run's figures
    and the evaluation error from episode 5."""
    rows = {r["episode"]: r for r in data["rows"]}

    def w(eps: range, key: str) -> float:
        return float(np.mean([rows[e][key] for e in eps]))

    def lat(eps: range, key: str) -> float:
        return float(np.mean([np.mean(rows[e][key]) for e in eps]))

    out = []
    for label, eps in (("episodes 6-10", range(6, 11)), ("episodes 96-100", range(96, 101))):
        out.append(
            [
                label,
                lat(eps, "act_ms") + lat(eps, "observe_ms"),
                w(eps, "act_ms_p99"),
                w(eps, "observe_ms_p99"),
                w(eps, "sweep_ms"),
                w(eps, "rss_mb"),
                w(eps, "n_dynamics"),
                w(eps, "n_value"),
                sum(rows[e]["missed_deadlines"] for e in eps),
            ]
        )
    heads = ["window", "act+obs mean ms", "act p99", "obs p99", "sweep ms", "RSS MiB"]
    heads += ["|D^d|", "|D^v|", "missed"]
    cells = [
        [o[0]] + [f"{x:.2f}" for x in o[1:6]] + [f"{x:.0f}" for x in o[6:8]] + [o[8]] for o in out
    ]
    a, b = out
    ov = data["overall"]
    e = np.array([rows[k]["eval_error"] for k in sorted(rows)])
    ratio = np.median(e[4:]) / PENDULUM_OPTIMUM
    within = int((e[4:] <= 1.10 * PENDULUM_OPTIMUM).sum())
    return (
        f"{table(heads, cells)}\n"
        f"ratio 96-100 / 6-10: step {b[1] / a[1]:.2f}, sweep {b[4] / a[4]:.2f}, "
        f"RSS {b[5] / a[5]:.3f}\n"
        f"all {ov['steps']} ticks: act p50 / p99 / max {ov['act_ms_p50']:.2f} / "
        f"{ov['act_ms_p99']:.2f} / {ov['act_ms_max']:.2f} ms, observe p99 "
        f"{ov['observe_ms_p99']:.2f} ms, adoption p99 {ov['adopt_ms_p99']:.2f} ms, missed "
        f"deadlines {ov['missed_deadlines']}, sweeps per step (median) "
        f"{ov['sweeps_per_step_median']}\n"
        f"eval error / optimum, episodes 5-100: median {ratio:.3f}, within 1.10x: {within} of "
        f"{e[4:].size}"
    )


REALTIME_FLAT = "docs/data/realtime_seed0_100ep_issue25.json"
"""The real-time agent over 100 episodes after issue "Every transition counts"
(``benchmarks/realtime.py --episodes 100``)."""


def _realtime_flat(root: Path) -> str:
    """:func:`realtime_flat_text` of :data:`REALTIME_FLAT`."""
    data = _load(root, REALTIME_FLAT)
    m = data["machine"]
    return (
        f"`python benchmarks/realtime.py --episodes 100 --json {REALTIME_FLAT}` at commit "
        f"{m.get('commit')}, {m.get('date')}, then `python benchmarks/realtime_flat.py "
        f"{REALTIME_FLAT}`:\n\n```text\n{realtime_flat_text(data)}\n```\n"
    )


def learn_speed_table(runs: Sequence[dict]) -> str:
    """``benchmarks/learn_speed.py``'s table: per run the wall and CPU time of ``learn``, ms per
    step, rounds of GP^d / GP^v, the greedy return (mean +- std over the 10 starts) at each
    checkpoint and the value guard's divergences; then the mean per schedule."""
    pts = runs[0]["checkpoints"]
    head = ["schedule", "seed", "wall s", "cpu s", "ms/step", "rounds d/v"]
    head += [f"return @ {c}" for c in pts] + ["diverged"]
    rows = []
    for r in runs:
        rows.append(
            [
                r["schedule"],
                r["seed"],
                f"{r['wall_s']:.1f}",
                f"{r['cpu_s']:.1f}",
                f"{r['ms_per_step']:.1f}",
                f"{r['rounds'].get('dynamics', 0)}/{r['rounds'].get('value', 0)}",
            ]
            + [f"{m:.1f} ± {sd:.1f}" for m, sd in zip(r["mean"], r["std"])]
            + [r.get("divergences", 0)]
        )
    by: dict[str, list[dict]] = {}
    for r in runs:
        by.setdefault(r["schedule"], []).append(r)
    for name, rs in by.items():
        if len(rs) < 2:
            continue
        rows.append(
            [f"**{name}**", f"mean of {len(rs)}"]
            + [f"{np.mean([r[k] for r in rs]):.1f}" for k in ("wall_s", "cpu_s", "ms_per_step")]
            + [""]
            + [f"{m:.1f}" for m in np.mean([r["mean"] for r in rs], axis=0)]
            + [""]
        )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _learn_speed(root: Path) -> str:
    """``learn`` on Pendulum-v1, old schedule against new (``docs/data/learn_speed.json``)."""
    data = _load(root, "docs/data/learn_speed.json")
    m = data["machine"]
    return (
        f"`benchmarks/learn_speed.py` at commit {m.get('commit')}, {m.get('date')}, torch "
        f"{m.get('torch')}, one thread per run, {data.get('jobs', 2)} runs at once on "
        f"{m.get('cpu_count', 2)} cores (wall time is shared: CPU time is each run's own):\n\n"
        f"{learn_speed_table(data['runs'])}\n"
    )


def threads_table(results: dict[str, dict]) -> str:
    """``benchmarks/threads.py``'s table: per ``"<learner> @ <n> thread(s)"`` the ``act`` and
    ``predict`` median / p99 and ``learn``'s ms per step."""
    rows = []
    for key, r in results.items():
        learner, _, threads = key.partition(" @ ")
        rows.append(
            [
                learner,
                threads,
                f"{r['act']['median_ms']:.2f} / {r['act']['p99_ms']:.2f}",
                f"{r['predict']['median_ms']:.2f} / {r['predict']['p99_ms']:.2f}",
                f"{r['learn']['ms_per_step']:.1f}",
            ]
        )
    heads = ["learner", "threads", "act ms p50 / p99", "predict ms p50 / p99", "learn ms/step"]
    return table(heads, rows)


def _learn_speed_solo(root: Path) -> str:
    """One ``learn`` run alone on the machine (``docs/data/learn_speed_solo.json``)."""
    data = _load(root, "docs/data/learn_speed_solo.json")
    m = data["machine"]
    return (
        f"`python benchmarks/learn_speed.py --schedules new --seeds 0 --jobs 1 --json "
        f"docs/data/learn_speed_solo.json` at commit {m.get('commit')}, {m.get('date')}, alone "
        f"on the machine:\n\n{learn_speed_table(data['runs'])}\n"
    )


def _threads_block(root: Path, rel: str) -> str:
    data = _load(root, rel)
    m = data["machine"]
    return (
        f"```text\n{rel}: commit {m.get('commit')}, {m.get('date')}, torch {m.get('torch')}, "
        f"torch's default {m.get('torch_threads')} threads, 1-minute load "
        f"{m.get('load_average_1min', float('nan')):.1f}\n{threads_table(data['results'])}\n```\n"
    )


def _threads(root: Path) -> str:
    """:func:`threads_table` of ``docs/data/threads.json`` (alone on the machine)."""
    return _threads_block(root, "docs/data/threads.json")


def _threads_loaded(root: Path) -> str:
    """:func:`threads_table` of ``docs/data/threads_loaded.json`` (a short run beside two
    other jobs on the two cores)."""
    return _threads_block(root, "docs/data/threads_loaded.json")


def learner_faults_table(results: dict[str, list[dict]]) -> str:
    """``benchmarks/learner_faults.py``'s markdown table: per case the runs and each figure
    (seconds: median and largest over the runs; other values: the first run's)."""
    rows = []
    for name, runs in results.items():
        cells = []
        for k in sorted({k for r in runs for k in r}):
            vals = [r[k] for r in runs]
            if all(isinstance(v, float) for v in vals):
                cells.append(f"{k} {np.median(vals):.2f} s (max {max(vals):.2f})")
            else:
                cells.append(f"{k} {vals[0]}")
        rows.append(f"| {name} | {len(runs)} | {'; '.join(cells)} |")
    head = "| case | runs | outcome (seconds: median, max) |\n|---|---|---|\n"
    return head + "\n".join(rows)


def _learner_faults(root: Path) -> str:
    """:func:`learner_faults_table` of ``docs/data/learner_faults.json``."""
    data = _load(root, "docs/data/learner_faults.json")
    m = data["machine"]
    return (
        f"`benchmarks/learner_faults.py` at commit {m.get('commit')}, {m.get('date')}:\n\n"
        f"{learner_faults_table(data['results'])}\n"
    )


BLOCKS: dict[str, Callable[[Path], str]] = {
    "reproduce-pendulum": _reproduce_pendulum,
    "paper-pendulum": _paper_pendulum,
    "readme-status": _readme_status,
    "gpdp-converged": _gpdp_converged,
    "sweep-tolerance-curves": _sweep_tolerance_curves,
    "blimp-mass-change": _blimp_mass_change,
    "paper-blimp": _paper_blimp,
    "realtime-curve": _realtime_curve,
    "realtime-curve-held": _realtime_curve_held,
    "default-curves": _default_curves,
    "exploration-curves": _exploration_curves,
    "value-until-curves": _value_until_curves,
    "fig2-runs": _fig2_runs,
    "sweep-floor": _sweep_floor,
    "learn-speed": _learn_speed,
    "learn-speed-solo": _learn_speed_solo,
    "threads": _threads,
    "threads-loaded": _threads_loaded,
    "learner-faults": _learner_faults,
    "realtime-flat-issue25": _realtime_flat,
}
"""Block name -> renderer (the repository root -> the block's markdown)."""


# ------------------------------------------------------------------ rendering
def render_block(name: str, root: str | Path = ".") -> str:
    """The markdown of block ``name`` from the results files under ``root``.

    Raises:
        InputValidationError: naming ``name`` if no such block exists.
    """
    if name not in BLOCKS:
        raise InputValidationError(f"name: no results block {name!r} (known: {sorted(BLOCKS)})")
    return BLOCKS[name](Path(root))


def render_text(text: str, root: str | Path = ".") -> str:
    """``text`` with every marked block re-rendered (unknown names raise, naming them)."""

    def sub(m: re.Match[str]) -> str:
        return m.group(1) + render_block(m.group("name"), root) + m.group(4)

    return _BLOCK.sub(sub, text)


def sync(
    root: str | Path = ".", documents: Sequence[str] = DOCUMENTS, *, check: bool = False
) -> list[str]:
    """Re-render the marked blocks of ``documents`` (relative to ``root``).

    Args:
        root: the repository root.
        documents: the files to look at.
        check: only report, write nothing.

    Returns:
        the documents whose blocks were (``check``: would be) rewritten.
    """
    root = Path(root)
    stale = []
    for rel in documents:
        path = root / rel
        text = path.read_text()
        new = render_text(text, root)
        if new != text:
            stale.append(rel)
            if not check:
                tmp = path.with_suffix(path.suffix + ".tmp")
                tmp.write_text(new)
                tmp.replace(path)
    return stale
