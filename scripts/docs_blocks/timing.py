"""The timing blocks: the sweep floor, the real-time loop, the learner's speed, threads, faults."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from benchmarks.common import table
from torchgpvi.evaluation import PENDULUM_OPTIMUM

from .files import load

__all__ = [
    "BLOCKS",
    "REALTIME_FLAT",
    "REALTIME_FLAT_RUNS",
    "REALTIME_RUNS",
    "SOAK",
    "realtime_text",
    "soak_text",
    "learn_speed_table",
    "learner_faults_table",
    "realtime_flat_text",
    "threads_table",
]


def _sweep_floor(root: Path) -> str:
    """``benchmarks/sweep_floor.py``'s table from ``docs/data/sweep_floor.json``."""
    data = load(root, "docs/data/sweep_floor.json")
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
"""The real-time agent over 100 episodes at release 0.3.0
(``benchmarks/realtime.py --episodes 100``)."""


def _realtime_flat(root: Path) -> str:
    """:func:`realtime_flat_text` of :data:`REALTIME_FLAT`."""
    data = load(root, REALTIME_FLAT)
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
    """``learn`` on Pendulum-v1 at ``from_env``'s defaults, the closed-form reward against the
    learned one (``docs/data/learn_speed.json``)."""
    data = load(root, "docs/data/learn_speed.json")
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
    data = load(root, "docs/data/learn_speed_solo.json")
    m = data["machine"]
    return (
        f"`python benchmarks/learn_speed.py --schedules new learned --seeds 0 --jobs 1 --json "
        f"docs/data/learn_speed_solo.json` at commit {m.get('commit')}, {m.get('date')}, alone "
        f"on the machine:\n\n{learn_speed_table(data['runs'])}\n"
    )


def _threads_block(root: Path, rel: str) -> str:
    data = load(root, rel)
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
    data = load(root, "docs/data/learner_faults.json")
    m = data["machine"]
    return (
        f"`benchmarks/learner_faults.py` at commit {m.get('commit')}, {m.get('date')}:\n\n"
        f"{learner_faults_table(data['results'])}\n"
    )


def soak_text(data: dict) -> str:
    """``benchmarks/soak.py``'s table (per window: the tick's median and p99, ``act`` /
    ``observe`` / adoption p99 in ms, missed deadlines, resident memory, support sizes) and its
    summary lines, from its ``--json`` results file."""
    rows = [
        [
            w["end_step"],
            f"{w['step_ms_median']:.2f}",
            f"{w['step_ms_p99']:.2f}",
            f"{w['act_ms_p99']:.2f}",
            f"{w['observe_ms_p99']:.2f}",
            f"{w['adopt_ms_p99']:.2f}",
            w["missed"],
            f"{w['rss_mb']:.0f}",
            w["n_dynamics"],
            w["n_value"],
        ]
        for w in data["windows"]
    ]
    cols = ["step", "median ms", "p99 ms", "act p99", "obs p99", "adopt p99", "missed", "RSS MiB"]
    summary = [
        f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}" for k, v in data["summary"].items()
    ]
    return table([*cols, "|D^d|", "|D^v|"], rows) + "\n\n" + "\n".join(summary)


def realtime_text(data: dict) -> str:
    """``benchmarks/realtime.py``'s report from its ``--json`` results file: per episode the
    median error over seeds, its ratio to the optimum, the seeds within 1.10 x, sweeps per step
    and the support sizes; then the latencies (ms) and the deadlines missed."""
    args, o = data["args"], data["overall"]
    overrides = {}
    for kv in args.get("set", []):
        k, v = kv.split("=", 1)
        overrides[k] = json.loads(v)
    mode = "deterministic" if args.get("deterministic") else "real-time (background learner)"
    lines = [
        f"pendulum at {args['hz']:g} Hz, {mode}, {args['seeds']} seed(s), overrides {overrides}",
        " ep  median  ratio  within1.10  sweeps/step  |D^d|  |D^v|",
    ]
    for r in data["per_episode"]:
        lines.append(
            f"{r['episode']:3d} {r['median_error']:7.1f} {r['median_ratio']:6.3f} "
            f"{r['within_1_10']:5d}/{r['seeds']:<4d} {r['sweeps_per_step']:10.1f} "
            f"{r['n_dynamics']:6.0f} {r['n_value']:6.0f}"
        )
    lines.append(
        f"act p50/p99/max {o['act_ms_p50']:.2f}/{o['act_ms_p99']:.2f}/{o['act_ms_max']:.2f} ms; "
        f"observe p50/p99/max {o['observe_ms_p50']:.2f}/{o['observe_ms_p99']:.2f}/"
        f"{o['observe_ms_max']:.2f} ms; adopt (slack) p50/p99/max {o['adopt_ms_p50']:.2f}/"
        f"{o['adopt_ms_p99']:.2f}/{o['adopt_ms_max']:.2f} ms; missed deadlines "
        f"{o['missed_deadlines']} of {o['steps']}; sweeps per step (median) "
        f"{o['sweeps_per_step_median']:.1f}"
    )
    return "\n".join(lines)


REALTIME_RUNS: dict[str, str] = {
    f"realtime-run-{Path(rel).stem.removeprefix('realtime_').replace('_', '-')}": rel
    for rel in (
        "docs/data/realtime_10seeds_20ep_lead_until300.json",
        "docs/data/realtime_10seeds_20ep_default_rerun.json",
        "docs/data/realtime_seed0_50ep_lead.json",
        "docs/data/realtime_10seeds_20ep_seeds10-19.json",
        "docs/data/realtime_10seeds_20ep_value_until200.json",
        "docs/data/realtime_10seeds_20ep_kept_map.json",
        "docs/data/realtime_10seeds_20ep.json",
        "docs/data/realtime_10seeds_10ep_max_sweeps0.json",
        "docs/data/realtime_seed0_50ep.json",
    )
}
"""The blocks of ``benchmarks/realtime.py`` runs -> their results files."""


def _text_block(text: Callable[[dict], str], rel: str) -> Callable[[Path], str]:
    """A renderer: ``text`` of the results file ``rel``, as a ``text`` code block."""

    def render(root: Path) -> str:
        return f"```text\n{text(load(root, rel))}\n```\n"

    return render


REALTIME_FLAT_RUNS = {
    "realtime-flat-lead": "docs/data/realtime_seed0_100ep_lead.json",
    "realtime-flat-rerun": "docs/data/realtime_seed0_100ep_a49fd88.json",
}
"""Earlier 100-episode runs (:func:`realtime_flat_text`, without the command line)."""


SOAK = {
    "soak-lead": "docs/data/soak_realtime_20000_lead.json",
    "soak-process": "docs/data/soak_realtime_20000.json",
}
"""The soak blocks' results files (``benchmarks/soak.py --steps 20000 --json ...``)."""


def gradient_act_table(rows: Sequence[dict]) -> str:
    """``benchmarks/gradient_act.py``'s rows as a markdown table."""
    head = (
        "| grid points | gradient steps | act ms median | act ms p99 | Q gap mean | Q gap max |\n"
        "|---|---|---|---|---|---|\n"
    )
    body = [
        f"| {r['grid_points']} | {r['gradient_steps'] or '0 (the grid argmax)'} | "
        f"{r['act_ms_median']:.2f} | {r['act_ms_p99']:.2f} | {r['q_gap_mean']:.2e} | "
        f"{r['q_gap_max']:.2e} |"
        for r in rows
    ]
    return head + "\n".join(body)


def _gradient_act(root: Path) -> str:
    """:func:`gradient_act_table` of ``docs/data/gradient_act.json``."""
    data = load(root, "docs/data/gradient_act.json")
    m, st = data["machine"], data["settings"]
    return (
        f"`benchmarks/gradient_act.py` at commit {m.get('commit')}, {m.get('date')} "
        f"({st['episodes']} learning episodes first, {st['states']} random states per row; "
        "the Q gap is to the best of a 2,001-point action grid):\n\n"
        f"{gradient_act_table(data['rows'])}\n"
    )


BLOCKS: dict[str, Callable[[Path], str]] = {
    "sweep-floor": _sweep_floor,
    "gradient-act": _gradient_act,
    "learn-speed": _learn_speed,
    "learn-speed-solo": _learn_speed_solo,
    "threads": _threads,
    "threads-loaded": _threads_loaded,
    "learner-faults": _learner_faults,
    "realtime-flat": _realtime_flat,
    **{name: _text_block(soak_text, rel) for name, rel in SOAK.items()},
    **{name: _text_block(realtime_text, rel) for name, rel in REALTIME_RUNS.items()},
    **{name: _text_block(realtime_flat_text, rel) for name, rel in REALTIME_FLAT_RUNS.items()},
}
"""The timing block names -> renderers."""
