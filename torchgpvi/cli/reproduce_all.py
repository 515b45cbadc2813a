"""``torchgpvi reproduce all``: every result the README and the docs quote, regenerated at the
current defaults by one command, as results files.

Four parts (``--parts`` picks some), each at the library's defaults:

* ``curves``: the default (deterministic) pendulum agent's learning curve on ``--seeds`` seeds
  and on as many held-out seeds after them: ``curves_seeds_0-9.json``,
  ``curves_seeds_10-19.json``;
* ``gpdp``: GPDP run to its tolerance on ``--gpdp-seeds`` seeds: ``gpdp.json``;
* ``pendulum-figures``: ``torchgpvi reproduce pendulum`` (Fig. 1, Fig. 2):
  ``reproduce_pendulum.json`` and its CSVs, the figures ``pendulum_fig1.png``,
  ``pendulum_fig2.png``;
* ``blimp``: ``torchgpvi train blimp`` over ``--blimp-repeats`` seeds (Fig. 3, Fig. 4 and the
  mass-change table): ``blimp.json`` and its CSVs, the figures ``blimp_fig3.png``,
  ``blimp_fig4.png``.

The results files go to ``--out`` (default: the run folder), the CSVs to ``<out>/csv/``, the
figures to ``--figures`` (default ``<out>/figures``), the runs' TensorBoard logs and checkpoints
to the run folder under ``--logdir``. ``<out>/index.json`` is the results file of the whole
reproduction: per part its files (relative to ``--out``), figures (relative to ``--figures``),
settings and seconds, and the machine (:func:`torchgpvi.provenance.machine`). Rerunning some
parts into the same ``--out`` keeps the others' entries.

A source checkout renders its docs from these files: ``python scripts/reproduce_all.py`` runs
this command into ``docs/data/current`` and ``docs/figures`` and then re-renders every marked
block of the README and the docs. The default run took 36 min on a 2-core CPU with
``--jobs 2``; ``--quick`` is a smoke test at toy sizes.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from torchgpvi.cli.common import (
    CLIError,
    RunArgs,
    RunFolder,
    check_min,
    check_writable_dir,
    run_command,
    write_json,
)

__all__ = ["PARTS", "ReproduceAll", "main", "run"]

ENV = "all"

Part = Literal["curves", "gpdp", "pendulum-figures", "blimp"]
PARTS: tuple[Part, ...] = ("curves", "gpdp", "pendulum-figures", "blimp")
"""The parts of the reproduction, in the order they run."""


@dataclass(frozen=True)
class ReproduceAll(RunArgs):
    """Regenerate every result the README and docs quote at the current defaults, as results
    files."""

    out: str | None = None
    """the folder of the results files: index.json, the parts' files, csv/ (None: the run folder)"""
    figures: str | None = None
    """the folder of the figures (None: <out>/figures)"""
    parts: tuple[Part, ...] = PARTS  # type: ignore[assignment]
    """the parts to run (the others' files are left as they are)"""
    seeds: int = 10
    """learning-curve seeds S..S+N-1 (S: --seed), and the held-out seeds S+N..S+2N-1 (>= 1)"""
    episodes: int = 10
    """learning episodes per curve run (>= 1)"""
    gpdp_seeds: int = 10
    """GPDP seeds S..S+N-1 (S: --seed; >= 1)"""
    figure_repeats: int = 5
    """seeds per nu of Fig. 1 (torchgpvi reproduce pendulum --repeats)"""
    blimp_repeats: int = 10
    """blimp seeds (torchgpvi train blimp --repeats)"""
    jobs: int = 2
    """worker processes (one torch thread each)"""
    backend: Literal["process", "ray"] = "process"
    """the runs on a local pool of --jobs processes or as Ray tasks (pip install torchgpvi[ray])"""
    ray_address: str | None = None
    """Ray cluster as ray.init takes it (None: RAY_ADDRESS, else a local instance)"""
    quick: bool = False
    """a smoke test at toy sizes"""


def check(args: ReproduceAll) -> None:
    """Every check that can fail, before any work (:class:`CLIError`)."""
    check_min(args.seed, "--seed", 0, "the first seed of every part")
    for flag, v, what in (
        ("--seeds", args.seeds, "learning-curve seeds"),
        ("--episodes", args.episodes, "episodes per run"),
        ("--gpdp-seeds", args.gpdp_seeds, "GPDP seeds"),
        ("--figure-repeats", args.figure_repeats, "seeds per nu"),
        ("--blimp-repeats", args.blimp_repeats, "blimp seeds"),
        ("--jobs", args.jobs, "worker processes"),
    ):
        check_min(v, flag, 1, what)
    if not args.parts:
        raise CLIError("--parts: name at least one part")
    if len(set(args.parts)) != len(args.parts):
        raise CLIError(f"--parts {' '.join(args.parts)}: parts must be distinct")
    if args.device != "cpu":
        raise CLIError(f"--device {args.device}: the experiments run on cpu worker processes")
    if args.out is not None:
        check_writable_dir(args.out, "--out")
    if args.figures is not None:
        check_writable_dir(args.figures, "--figures")
    check_writable_dir(args.logdir, "--logdir")
    if args.ray_address is not None and args.backend != "ray":
        raise CLIError(f"--ray-address {args.ray_address}: only with --backend ray")
    if args.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise CLIError("--backend ray: ray is not installed; pip install 'torchgpvi[ray]'")


# ---------------------------------------------------------------------------------- parts
@dataclass(frozen=True)
class _Paths:
    """Where one reproduction writes: results files, figures, the runs' own folders."""

    data: Path
    figures: Path
    work: Path


def _curves(args: ReproduceAll, to: _Paths) -> dict[str, Any]:
    from torchgpvi.evaluation import PENDULUM_OPTIMUM
    from torchgpvi.experiments import pendulum as ex

    data = to.data
    episodes = 5 if args.quick else args.episodes  # the docs quote episodes 3 and 5
    n = 1 if args.quick else args.seeds
    setting = ex.Setting("preset", {})
    s0 = args.seed
    (both,) = ex.run_learning_curves(  # own and held-out seeds in one pool
        [setting],
        list(range(s0, s0 + 2 * n)),
        episodes,
        jobs=args.jobs,
        on_run=lambda r: print(
            f"  curves seed {r.seed}: last error {r.records[-1].eval_error:.1f}, {r.seconds:.0f} s",
            flush=True,
        ),
    )
    files = []
    for i in (0, n):
        curve = dataclasses.replace(both, runs=both.runs[i : i + n])
        first = s0 + i
        name = f"curves_seeds_{first}-{first + n - 1}.json"
        settings = {
            "seeds": n,
            "first_seed": first,
            "episodes": episodes,
            "action_selection": "grid",
            "set": [],
            "jobs": args.jobs,
        }
        write_json(data / name, ex.curve_results(curve, settings, PENDULUM_OPTIMUM))
        files.append(name)
    return {"files": files, "settings": {"seeds": n, "episodes": episodes}}


def _gpdp(args: ReproduceAll, to: _Paths) -> dict[str, Any]:
    from torchgpvi.baselines.gpdp import gpdp_results, run_gpdp_seeds
    from torchgpvi.evaluation import PENDULUM_OPTIMUM

    data = to.data
    settings: dict[str, Any] = (
        {"n_states": 40, "max_sweeps": 30, "tol": 1e-6, "train_sweeps": 10}
        if args.quick
        else {"n_states": 400, "max_sweeps": 3000, "tol": 1e-6, "train_sweeps": 300}
    )
    seeds = list(range(args.seed, args.seed + (1 if args.quick else args.gpdp_seeds)))
    summary = run_gpdp_seeds(
        seeds,
        jobs=args.jobs,
        **settings,
        on_run=lambda r: print(
            f"  GPDP seed {r.seed}: error {r.eval_error:.1f}, {r.sweeps} sweeps, {r.seconds:.0f} s",
            flush=True,
        ),
    )
    # benchmarks/gpdp.py's settings names (what the docs' blocks read)
    named = {
        "seeds": len(seeds),
        "first_seed": args.seed,
        "states": settings["n_states"],
        "max_sweeps": settings["max_sweeps"],
        "tol": settings["tol"],
        "train_sweeps": str(settings["train_sweeps"]),
        "jobs": args.jobs,
    }
    write_json(data / "gpdp.json", gpdp_results(summary, named, PENDULUM_OPTIMUM))
    return {"files": ["gpdp.json"], "settings": named}


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dst)


def _copy_products(
    out: Path, to: _Paths, renames: dict[str, str], csv_prefix: str
) -> tuple[list[str], list[str]]:
    """Copy ``out``'s CSVs to ``<data>/csv/`` (``<prefix>_<name>``) and its PNGs to the figures
    folder under the names of ``renames``; returns the CSVs written (relative to the data
    folder) and the figures written (their names)."""
    csvs, figures = [], []
    for f in sorted(out.glob("*.csv")):
        _copy(f, to.data / "csv" / f"{csv_prefix}_{f.name}")
        csvs.append(f"csv/{csv_prefix}_{f.name}")
    for src, dst in renames.items():
        if (out / src).exists():
            _copy(out / src, to.figures / dst)
            figures.append(dst)
    return csvs, figures


def _pendulum_figures(args: ReproduceAll, to: _Paths) -> dict[str, Any]:
    from torchgpvi.cli import reproduce_pendulum as rp

    sub = rp.ReproducePendulum(
        seed=args.seed,
        logdir=str(to.work),
        name="pendulum_figures",
        progress=args.progress,
        repeats=1 if args.quick else args.figure_repeats,
        episodes=5 if args.quick else args.episodes,
        nu=(0.2,) if args.quick else (0.1, 0.2, 0.5),
        gpdp_seeds=1 if args.quick else 5,
        gpdp_states=40 if args.quick else 400,
        gpdp_sweeps=30 if args.quick else 3000,
        jobs=args.jobs,
        backend=args.backend,
        ray_address=args.ray_address,
        out=str(to.work / "pendulum_figures_out"),
    )
    if rp.run(sub) != 0:
        raise RuntimeError("torchgpvi reproduce pendulum failed")
    out = Path(sub.out)
    _copy(out / "summary.json", to.data / "reproduce_pendulum.json")
    renames = {
        "fig1_learning_curve.png": "pendulum_fig1.png",
        "fig2_angle.png": "pendulum_fig2.png",
    }
    csvs, figures = _copy_products(out, to, renames, "pendulum")
    keep = ("repeats", "episodes", "nu", "gpdp_seeds", "gpdp_states", "gpdp_sweeps")
    settings = {k: getattr(sub, k) for k in keep}
    return {"files": ["reproduce_pendulum.json", *csvs], "figures": figures, "settings": settings}


def _blimp(args: ReproduceAll, to: _Paths) -> dict[str, Any]:
    from torchgpvi.cli import train_blimp as tb

    quick: dict[str, Any] = (
        {
            "duration": 20.0,
            "eval_steps": 10,
            "adaptation_duration": 30.0,
            "change_time": 10.0,
            "steady_window": 5.0,
        }
        if args.quick
        else {}
    )
    sub = tb.TrainBlimp(
        seed=args.seed,
        logdir=str(to.work),
        name="blimp",
        progress=args.progress,
        repeats=1 if args.quick else args.blimp_repeats,
        out=str(to.work / "blimp_out"),
        results=str(to.data / "blimp.json"),
        **quick,
    )
    if tb.run(sub) != 0:
        raise RuntimeError("torchgpvi train blimp failed")
    renames = {"fig3_learning.png": "blimp_fig3.png", "fig4_mass_change.png": "blimp_fig4.png"}
    csvs, figures = _copy_products(Path(sub.out), to, renames, "blimp")
    keep = ("repeats", "duration", "adaptation_duration", "change_time", "mass_change")
    settings = {k: getattr(sub, k) for k in keep}
    return {"files": ["blimp.json", *csvs], "figures": figures, "settings": settings}


_RUNNERS = {
    "curves": _curves,
    "gpdp": _gpdp,
    "pendulum-figures": _pendulum_figures,
    "blimp": _blimp,
}


# ------------------------------------------------------------------------------------ run
def _old_parts(index_path: Path, quick: bool) -> dict[str, Any]:
    """The entries of an earlier reproduction into the same folder (at the same ``--quick``)."""
    if not index_path.exists():
        return {}
    with open(index_path) as fh:
        old = json.load(fh)
    return dict(old.get("parts", {})) if old.get("quick") == quick else {}


def run(args: ReproduceAll) -> int:
    """The command's body (after parsing)."""
    check(args)
    import torch

    from torchgpvi import _parallel
    from torchgpvi.provenance import machine

    torch.set_num_threads(1)
    _parallel.use_backend(args.backend, args.ray_address)
    folder = RunFolder(args.logdir, args.name or "reproduce_all", ENV, args.seed)
    with folder.starting():
        write_json(folder / "config.json", dataclasses.asdict(args))
    data = folder.path if args.out is None else Path(args.out)
    to = _Paths(data, data / "figures" if args.figures is None else Path(args.figures), folder.path)
    to.data.mkdir(parents=True, exist_ok=True)
    to.figures.mkdir(parents=True, exist_ok=True)
    index_path = to.data / "index.json"
    index: dict[str, Any] = {"parts": _old_parts(index_path, args.quick)}
    t_start = time.perf_counter()
    for part in PARTS:
        if part not in args.parts:
            continue
        print(f"== {part}", flush=True)
        t0 = time.perf_counter()
        entry = _RUNNERS[part](args, to)
        entry["seconds"] = time.perf_counter() - t0
        entry["machine"] = machine("cpu")
        index["parts"][part] = entry
        index.update(quick=args.quick, machine=machine("cpu"))
        write_json(index_path, index)  # after every part: a later failure keeps the earlier
        print(f"== {part}: {entry['seconds']:.0f} s, wrote {', '.join(entry['files'])}")
    index["seconds"] = time.perf_counter() - t_start
    write_json(index_path, index)
    print(f"wrote {index_path} ({index['seconds']:.0f} s)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``torchgpvi reproduce all [OPTIONS]`` (``--help`` lists them)."""
    return run_command("torchgpvi reproduce all", ReproduceAll, run, argv)
