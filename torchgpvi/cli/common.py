"""What every ``torchgpvi`` subcommand shares: the common options, the checks that run before
any work, the run folder and the one progress bar.

Every bad value is turned into one line on stderr (``torchgpvi train pendulum: error: ...``)
that says what to do, and exit status 2, before anything is created.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchgpvi.config import AgentConfig
from torchgpvi.errors import InputValidationError, TorchGPVIWarning

__all__ = [
    "CLIError",
    "Progress",
    "RunArgs",
    "RunFolder",
    "agent_overrides",
    "check_cpu_only",
    "check_device",
    "check_min",
    "check_writable_dir",
    "check_writable_file",
    "config_overrides",
    "hparams",
    "output_folder",
    "plain_args",
    "run_command",
    "save_figures",
    "write_json",
]


class CLIError(Exception):
    """A bad command-line value; its message is the one line the user sees."""


@dataclass(frozen=True)
class RunArgs:
    """Options of every subcommand."""

    seed: int = 0
    """seed of the agent, its preloaded value states and the environment (>= 0)"""
    device: str = "cpu"
    """torch device of the models: cpu, cuda or cuda:N (cuda needs a CUDA build of torch)"""
    logdir: str = "runs"
    """root of the run folders: each run writes into <logdir>/<name>__<env>__<seed>__<time>/"""
    name: str | None = None
    """the run's name in its folder name (None: the subcommand, e.g. train)"""
    progress: bool = True
    """one progress bar over the whole run with its ETA (on a terminal; plain lines otherwise)"""


# ------------------------------------------------------------------------------- checks
def check_min(value: int, flag: str, minimum: int, what: str) -> None:
    """Raise :class:`CLIError` unless ``value >= minimum``."""
    if value < minimum:
        raise CLIError(f"{flag} {value}: must be >= {minimum} ({what})")


def check_device(spec: str) -> str:
    """The device string if torch can use it here, else :class:`CLIError` saying what to do."""
    from torchgpvi._validation import check_device as check
    from torchgpvi.errors import InputValidationError

    try:
        check(spec, "--device")
    except InputValidationError as exc:
        msg = str(exc).replace("--device: ", "--device ", 1)
        msg = re.sub(r"use cpu$", "use --device cpu", msg)
        raise CLIError(msg) from None
    return spec


def check_cpu_only(device: str, why: str) -> None:
    """Raise :class:`CLIError` unless ``device`` is ``cpu``; ``why`` says what runs on it."""
    if device != "cpu":
        raise CLIError(f"--device {device}: {why}; use --device cpu")


def _writable_ancestor(path: Path, flag: str, shown: str) -> None:
    anc = path
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise CLIError(f"{flag} {shown}: {anc} is a file, not a folder; choose another path")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise CLIError(f"{flag} {shown}: cannot write in {anc}; choose a writable folder")


def check_writable_dir(path: str | os.PathLike[str], flag: str) -> Path:
    """A folder that exists and is writable, or can be created; else :class:`CLIError`."""
    p = Path(path).absolute()
    if p.exists() and not p.is_dir():
        raise CLIError(f"{flag} {path}: exists and is not a folder; choose another path")
    _writable_ancestor(p, flag, os.fspath(path))
    return p


def check_writable_file(path: str | os.PathLike[str], flag: str) -> Path:
    """A file path whose folder exists or can be created and is writable; else
    :class:`CLIError`."""
    p = Path(path).absolute()
    if p.is_dir():
        raise CLIError(f"{flag} {path}: is a folder; give a file path")
    if p.exists() and not os.access(p, os.W_OK):
        raise CLIError(f"{flag} {path}: the file is not writable; choose another path")
    _writable_ancestor(p.parent, flag, os.fspath(path))
    return p


# ---------------------------------------------------------------------------- run folder
class RunFolder:
    """``<logdir>/<name>__<env>__<seed>__<time>/``: config, results, checkpoint, TensorBoard.

    Nothing is created until :meth:`starting`; if the start fails (an exception inside that
    block), the folder is removed again, so a failed start leaves nothing behind.
    """

    def __init__(self, logdir: str | os.PathLike[str], name: str, env: str, seed: int) -> None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.path = Path(logdir) / f"{name}__{env}__{seed}__{stamp}"
        i = 1
        while self.path.exists():  # two runs in one second
            i += 1
            self.path = Path(logdir) / f"{name}__{env}__{seed}__{stamp}-{i}"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    @contextmanager
    def starting(self) -> Iterator[RunFolder]:
        """Create the folder; remove it (and what was written into it) if the block raises."""
        created = not self.path.exists()
        self.path.mkdir(parents=True, exist_ok=True)
        try:
            yield self
        except BaseException:
            if created:
                shutil.rmtree(self.path, ignore_errors=True)
            raise


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as JSON atomically (NaN and inf become ``null``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(_clean(data), fh, indent=2)
    os.replace(tmp, p)


def output_folder(folder: RunFolder, out: str | os.PathLike[str] | None) -> Path:
    """``--out`` (``None``: the run folder), created."""
    path = folder.path if out is None else Path(out)
    path.mkdir(parents=True, exist_ok=True)
    return path


def save_figures(out: Path, figures: Mapping[str, Callable[[], Any]]) -> list[str]:
    """Draw each figure (name -> a function returning a matplotlib figure), save it as
    ``out/<name>`` at 120 dpi and close it; the names written."""
    import matplotlib.pyplot as plt

    for name, draw in figures.items():
        fig = draw()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
    return list(figures)


def _clean(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def config_overrides(config: AgentConfig, base: AgentConfig) -> dict[str, Any]:
    """The settings that turn ``base`` into ``config``: top-level fields and, per section, a
    mapping of the changed fields (what :meth:`AgentConfig.replace` takes)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        new, old = getattr(config, f.name), getattr(base, f.name)
        if dataclasses.is_dataclass(new):
            changed = {
                g.name: getattr(new, g.name)
                for g in dataclasses.fields(new)
                if getattr(new, g.name) != getattr(old, g.name)
            }
            if changed:
                out[f.name] = changed
        elif new != old:
            out[f.name] = new
    return out


def agent_overrides(config: AgentConfig, base: AgentConfig) -> dict[str, Any]:
    """:func:`config_overrides` without ``seed`` (the commands take ``--seed`` instead)."""
    out = config_overrides(config, base)
    out.pop("seed", None)
    return out


def plain_args(args: Any, agent: AgentConfig, folder: RunFolder) -> dict[str, Any]:
    """The command's arguments as plain data (``config.json``, the results files): every
    option, the agent's configuration ``agent`` and the run folder."""
    return {**dataclasses.asdict(args), "agent": agent.to_dict(), "run_dir": str(folder.path)}


def hparams(plain: Mapping[str, Any]) -> dict[str, Any]:
    """The arguments TensorBoard's HParams get: :func:`plain_args` without the unset ones."""
    return {k: v for k, v in plain.items() if v is not None}


# ------------------------------------------------------------------------------ progress
def _fmt_s(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """One bar over the whole run (tqdm, with its ETA) on a terminal; plain lines otherwise.

    Args:
        total: work units of the whole run (environment steps, or seeds).
        unit: their name.
        enabled: ``--progress`` (``False``: plain lines only).
        stream: where it goes (default ``sys.stdout``; the bar only if it is a terminal).
    """

    def __init__(self, total: int, unit: str, enabled: bool = True, stream: Any = None) -> None:
        self.stream = sys.stdout if stream is None else stream
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        self.bar = None
        isatty = getattr(self.stream, "isatty", None)
        if enabled and callable(isatty) and isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit=unit, file=self.stream, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        """``n`` more units done."""
        self.done += n
        if self.bar is not None:
            self.bar.update(n)

    def status(self, **values: Any) -> None:
        """Show ``values`` (e.g. the latest evaluation error) beside the bar."""
        if self.bar is not None:
            self.bar.set_postfix(values, refresh=True)

    def eta(self) -> str:
        """The remaining time at the rate so far (``m:ss``; ``?`` before any unit)."""
        if self.done == 0:
            return "?"
        rate = (time.perf_counter() - self.t0) / self.done
        return _fmt_s(rate * (self.total - self.done))

    def line(self, text: str) -> None:
        """Print one line (above the bar on a terminal)."""
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# ------------------------------------------------------------------------------- running
def run_command(
    prog: str,
    args_type: type,
    main: Callable[[Any], int],
    argv: Sequence[str] | None,
    description: str | None = None,
) -> int:
    """Parse ``argv`` into ``args_type`` with tyro and run ``main(args)``.

    A :class:`CLIError` or an :class:`InputValidationError` (a bad agent setting) becomes one
    line ``<prog>: error: <message>`` on stderr and exit status 2. Ctrl-C becomes one line
    ``<prog>: interrupted ...`` and exit status 130; what the command wrote so far (the results
    and checkpoint of every finished episode, the TensorBoard events) stays, and the learner
    process is stopped on the way out (the commands' ``finally``).
    """
    import tyro

    try:
        with _one_line_value_errors():
            args = tyro.cli(
                args_type,
                args=list(sys.argv[1:] if argv is None else argv),
                prog=prog,
                description=description,
            )
        return main(args)
    except (CLIError, InputValidationError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        note = f" ({exc.args[0]})" if exc.args and exc.args[0] else ""
        print(f"{prog}: interrupted; the results written so far are kept{note}", file=sys.stderr)
        return 130


@contextmanager
def _one_line_value_errors() -> Iterator[None]:
    """Turn tyro's box for a value a config dataclass rejected (an ``InputValidationError``
    from ``__post_init__``, e.g. ``--agent.gamma 1.5``) into a :class:`CLIError` line.

    Uses tyro's parse-error hook (``tyro._errors.on_parse_error``, marked unstable by tyro);
    where it is missing, tyro's own box is shown instead. Other parse errors (an unknown flag,
    a value of the wrong type) keep tyro's message, which names the flag and its choices.
    """
    try:
        from tyro._errors import InstantiationFailure, on_parse_error
    except ImportError:  # pragma: no cover - another tyro
        yield
        return

    def hook(event: object) -> None:
        if isinstance(event, InstantiationFailure):
            msg = str(event.message).strip()
            arg = getattr(event, "argument", None)
            flags = getattr(getattr(arg, "lowered", None), "name_or_flags", None)
            where = f"{'/'.join(flags)}: " if flags else ""
            raise CLIError(f"{where}{msg} (see --help)")

    with on_parse_error(hook):
        yield


def close_agent(agent: Any, *, interrupted: bool) -> None:
    """Close ``agent`` at the end of a command. After Ctrl-C (``interrupted``) what closing has
    to say (e.g. transitions the learner process had not learned yet, discarded) is folded into
    the command's one ``interrupted`` line: a ``KeyboardInterrupt`` carrying it is raised."""
    if not interrupted:
        agent.close()
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        agent.close()
    notes = [str(w.message) for w in caught if issubclass(w.category, TorchGPVIWarning)]
    for w in caught:  # anything else is not the library's to fold: shown as it came
        if not issubclass(w.category, TorchGPVIWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    raise KeyboardInterrupt("; ".join(notes)) if notes else KeyboardInterrupt()
