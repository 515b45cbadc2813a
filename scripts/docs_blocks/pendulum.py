"""The pendulum's blocks: learning curves, GPDP, the paper's figures, the real-time curves."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from benchmarks.common import table
from torchgpvi.evaluation import PENDULUM_OPTIMUM
from torchgpvi.statistics import curve_figures

from .files import current, current_files, fmt, load, sci

__all__ = [
    "BLOCKS",
    "curve_errors",
    "curve_row",
    "curve_summary",
    "curves_table",
    "gpdp_report",
    "realtime_comparison",
]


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
                fmt(r["median_within_110_from"], "d"),
                fmt(r["transitions_to_105"], "d"),
            ]
            for label, r in rows
        ],
    )


def _readme_status(root: Path) -> str:
    """The README's status sentence: the default agent's curve on seeds 0-9 and 10-19."""
    own = curve_row(current(root, "curves", 0))
    held = curve_row(current(root, "curves", 1))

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
    data = current(root, "gpdp")
    return f"```text\n{gpdp_report(data['runs'], data['summary']['optimum'])}\n```\n"


def _sweep_tolerance_curves(root: Path) -> str:
    """The learning curves of one sweep per transition against sweeping to a tolerance."""
    rows = [
        ("one sweep per transition (the default)", "docs/data/exploration/eps0.1.json"),
        ("to 1e-3, at most 20, no guard", "docs/data/converged/tol1e-3_limit20_unguarded.json"),
        ("to 1e-3, at most 20, guard", "docs/data/converged/tol1e-3_limit20_guarded.json"),
    ]
    body = curves_table([(label, curve_row(load(root, rel))) for label, rel in rows])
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
    body = curves_table([(label, curve_row(load(root, rel))) for label, rel in VALUE_UNTIL])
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
        r = curve_row(load(root, f"docs/data/exploration/{name}.json"))
        rows.append((r["settings"], r))
    return f"```text\n{curves_table(rows)}\n```\n"


def _paper_pendulum(root: Path) -> str:
    """The pendulum rows of "the paper's numbers next to ours": the default agent's curve
    (seeds 0-9) and the converged GPDP."""
    curve = current(root, "curves")
    curve_file = current_files(root, "curves")[0]
    gpdp_file = current_files(root, "gpdp")[0]
    opt = curve.get("optimum", PENDULUM_OPTIMUM)
    runs = curve["runs"]
    errors = np.array([[r["eval_error"] for r in run] for run in runs], float)
    ratios = errors / opt
    n_seeds, n_eps = errors.shape
    med = np.median(errors, axis=0)
    pooled = float(np.median(errors[:, 4:]))
    gpdp = current(root, "gpdp")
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
            f" {len(g_err)} seeds, {g_conv} converged to {sci(gpdp['settings']['tol'])} per sweep "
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

    data = current(root, "pendulum-figures")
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
        data = load(root, rel)
        row = curve_row(data)
        s = curve_summary(data)
        med5 = float(np.median(np.asarray(row["median"])[4:])) if s.episodes.size >= 5 else None
        parts.append(
            f"seeds {row['seeds']} (`{rel}`), optimum {s.optimum:.3f}:\n"
            f"{format_curve_table(s)}\n"
            f"seed-episodes within 1.10x over episodes 3-{row['episodes']}: "
            f"{100 * row['within_110_from_3']:.0f} %; median within 1.10x from episode "
            f"{fmt(row['median_within_110_from'], 'd')}; transitions until the median is within "
            f"1.05x: {fmt(row['transitions_to_105'], 'd')}"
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
    text, _ = realtime_comparison(load(root, REALTIME_CURVE), load(root, SYNC_CURVE))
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
    text, _ = realtime_comparison(load(root, REALTIME_CURVE_HELD), load(root, SYNC_CURVE_HELD))
    return (
        f"`python benchmarks/realtime_curve.py {REALTIME_CURVE_HELD} {SYNC_CURVE_HELD}`:"
        f"\n\n```text\n{text}\n```\n"
    )


def _fig2_runs(root: Path) -> str:
    """Which of Fig. 2's evaluation runs balanced (the ``pendulum-figures`` part's ``fig2``)."""
    from torchgpvi.experiments.pendulum_curves import BALANCED_FACTOR

    data = current(root, "pendulum-figures")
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


BLOCKS: dict[str, Callable[[Path], str]] = {
    "reproduce-pendulum": _reproduce_pendulum,
    "paper-pendulum": _paper_pendulum,
    "readme-status": _readme_status,
    "gpdp-converged": _gpdp_converged,
    "sweep-tolerance-curves": _sweep_tolerance_curves,
    "realtime-curve": _realtime_curve,
    "realtime-curve-held": _realtime_curve_held,
    "default-curves": _default_curves,
    "exploration-curves": _exploration_curves,
    "value-until-curves": _value_until_curves,
    "fig2-runs": _fig2_runs,
}
"""The pendulum's block names -> renderers."""
