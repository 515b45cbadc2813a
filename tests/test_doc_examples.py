"""Every code block of ``README.md`` and ``docs/*.md``, run as a reader would run it.

* ```` ```python ```` blocks are executed in a temporary working directory, seeded (``random``,
  ``numpy``, ``torch``), with the package of this checkout. A block runs in a fresh namespace,
  unless it reads names an earlier block on its page defines (a continuation): then those
  blocks run first, in page order, in one namespace.
* ```` ```bash ```` / ```` ```sh ```` / ```` ```console ```` blocks: every command that runs
  ``torchgpvi ...``, ``python scripts/...``, ``python benchmarks/...`` or ``make ...`` is parsed by
  the command's own argument parser (tyro or argparse) with the block's arguments, in process,
  and stopped right after parsing; ``--help`` prints its help. A flag that no longer exists
  fails. ``make X`` must be a target; its expanded recipe (``make -n``) is checked the same way.
  Other commands (``pip``, ``python3 -m venv``, ``tensorboard``) are not the project's.
* ```` ```text ```` blocks are output, not run.

An HTML comment on the line before a block marks it: ``<!-- doc-test: slow -->`` (a long run,
in ``-m slow`` only), ``<!-- doc-test: skip (why) -->`` (cannot run by nature: reported as a
skip), ``<!-- doc-test: slow; setup: CMD -->`` (run the shell command ``CMD`` in the working
directory first). Slow and skipped blocks carry ``slow`` / ``skip`` in their test ids.
"""

from __future__ import annotations

import argparse
import ast
import builtins
import contextlib
import importlib
import os
import random
import re
import runpy
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL = {"bash", "sh", "console", "shell"}
RUN = {"python"} | SHELL
NOT_RUN = {"text"}  # output shown on the page
_FENCE = re.compile(r"^(?P<indent> *)```(?P<lang>[\w-]*)\s*$")
_MARK = re.compile(r"^\s*<!--\s*doc-test:\s*(?P<body>.*?)\s*-->\s*$")
_ENTRY_POINTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
_PROJECT = re.compile(r"^(torchgpvi|python3? +(scripts|benchmarks)/\S+\.py|make)\b")


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    slow: bool = False
    skip: str | None = None
    setup: str | None = None
    deps: list[Block] = field(default_factory=list)

    @property
    def id(self) -> str:
        tag = ":skip" if self.skip else ":slow" if self.slow else ""
        page = self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page.name
        return f"{page}:{self.line}:{self.lang}{tag}"


def _directive(block: Block, body: str) -> None:
    for part in (p.strip() for p in body.split(";")):
        if part == "slow" or part.startswith("slow ("):  # an optional "(why)"
            block.slow = True
        elif part.startswith("skip"):
            reason = part.removeprefix("skip").strip().strip("()")
            if not reason:
                raise ValueError(f"{block.id}: a doc-test skip needs a reason in parentheses")
            block.skip = reason
        elif part.startswith("setup:"):
            block.setup = part.removeprefix("setup:").strip()
        else:
            raise ValueError(f"{block.id}: unknown doc-test directive {part!r}")


def parse_page(page: Path) -> list[Block]:
    """The fenced blocks of one page, with their directives and continuations resolved."""
    lines = page.read_text().splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m or not m["lang"]:
            if m:  # an unlabelled fence: say what it is
                raise ValueError(f"{page.name}:{i + 1}: a code block without a language")
            i += 1
            continue
        indent, start = len(m["indent"]), i
        body: list[str] = []
        i += 1
        while not re.match(r"^ *```\s*$", lines[i]):
            body.append(lines[i][indent:])
            i += 1
        b = Block(page, start + 1, m["lang"], "\n".join(body) + "\n")
        j = start - 1
        while j >= 0 and not lines[j].strip():
            j -= 1
        if j >= 0 and (mark := _MARK.match(lines[j])):
            _directive(b, mark["body"])
        blocks.append(b)
        i += 1
    _link_continuations([b for b in blocks if b.lang == "python"])
    return blocks


def _names(code: str) -> tuple[set[str], set[str]]:
    """(names the code binds, names it reads before or without binding them)."""
    tree = ast.parse(code)
    bound: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, (ast.Store, ast.Del)):
            bound.add(node.id)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            bound |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
    read = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    return bound, read - bound - set(dir(builtins))


def _link_continuations(blocks: list[Block]) -> None:
    """A block that reads a name an earlier block binds continues that block (and its own)."""
    defined: list[tuple[Block, set[str]]] = []
    for b in blocks:
        bound, free = _names(b.code)
        deps = [a for a, names in defined if names & free]
        closure: list[Block] = []
        for d in deps:
            closure += [x for x in [*d.deps, d] if x not in closure]
        b.deps = sorted(closure, key=lambda x: x.line)
        if any(d.slow for d in b.deps):
            b.slow = True
        defined.append((b, bound))


BLOCKS = [b for page in PAGES for b in parse_page(page)]


def _param(b: Block):
    marks = [pytest.mark.slow] if b.slow else []
    return pytest.param(b, id=b.id, marks=marks)


def test_every_block_is_runnable_or_output():
    """No block is silently left out: each is python, shell (run) or text (output)."""
    langs = {b.lang for b in BLOCKS}
    assert langs <= RUN | NOT_RUN, langs - RUN - NOT_RUN
    fences = sum(p.read_text().count("```") for p in PAGES) // 2
    assert len(BLOCKS) == fences
    run = [b for b in BLOCKS if b.lang in RUN]
    # the inventory this test runs (a page that loses or gains a block changes it on purpose)
    assert len(run) >= 35 and sum(b.skip is not None for b in run) <= 2, [b.id for b in run]


def test_directives_and_continuations_are_read(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(
        "```python\nx = 1\n```\n\n<!-- doc-test: slow -->\n```python\ny = 2\n```\n"
        "\n```python\nprint(x + 1)\n```\n\n```python\nprint(y)\n```\n"
        "<!-- doc-test: skip (needs CUDA) -->\n```bash\nnvidia-smi\n```\n"
    )
    a, b, c, d, e = parse_page(page)
    assert (a.slow, b.slow, c.deps, c.slow, d.deps, d.slow) == (False, True, [a], False, [b], True)
    assert e.skip == "needs CUDA" and e.id.endswith(":skip")
    page.write_text("<!-- doc-test: slwo -->\n```python\nx = 1\n```\n")
    with pytest.raises(ValueError, match="unknown doc-test directive"):
        parse_page(page)


# --------------------------------------------------------------------------- python
@contextlib.contextmanager
def _at(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def _seed() -> None:
    random.seed(0)
    np.random.seed(0)  # noqa: NPY002 - a block may draw from the legacy global state
    torch.manual_seed(0)


def _run_python(b: Block, tmp_path: Path) -> None:
    ns: dict[str, object] = {"__name__": "__doc_example__"}
    saved = torch.get_num_threads()
    with _at(tmp_path):
        _seed()
        for part in [*b.deps, b]:
            exec(compile(part.code, part.id, "exec"), ns)  # noqa: S102 - the docs' own code
    torch.set_num_threads(saved)


# ---------------------------------------------------------------------------- shell
class _Parsed(BaseException):
    """Raised right after a command's parser accepted its arguments (nothing runs)."""


def _commands(code: str) -> list[list[str]]:
    """The block's commands as words: continuation lines joined, ``$`` prompts and comments
    dropped, ``a && b`` and ``a; b`` split, ``nice -n N`` and ``.venv/bin/`` removed."""
    out: list[list[str]] = []
    for line in re.sub(r"\\\n", " ", code).splitlines():
        lex = shlex.shlex(line.strip().removeprefix("$ "), posix=True, punctuation_chars=";&|")
        lex.whitespace_split = True
        cmd: list[str] = []
        for word in [*lex, ";"]:
            if word in (";", "&&", "||", "|", "&"):
                out += [_normalise(cmd)] if cmd else []
                cmd = []
            else:
                cmd.append(word)
    return out


def _normalise(words: list[str]) -> list[str]:
    if words[:1] == ["nice"]:
        words = words[3:] if words[1] == "-n" else words[2:]
    if words and words[0].startswith(".venv/bin/"):
        words = [words[0].removeprefix(".venv/bin/"), *words[1:]]
    return words


def _parse_only(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    """Run ``argv`` (``torchgpvi ...`` or ``python FILE ...``) in this process until its parser
    has parsed; the exit status (0: parsed or help printed)."""
    import tyro

    real_tyro, real_argparse = tyro.cli, argparse.ArgumentParser.parse_args

    def tyro_cli(*a, **k):
        real_tyro(*a, **k)
        raise _Parsed

    def parse_args(self, *a, **k):
        real_argparse(self, *a, **k)
        raise _Parsed

    monkeypatch.setattr(tyro, "cli", tyro_cli)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    if argv[0] in _ENTRY_POINTS:  # the console command pyproject.toml declares
        module, func = _ENTRY_POINTS[argv[0]].split(":")
        monkeypatch.setattr(sys, "argv", argv)
        target = lambda: sys.exit(getattr(importlib.import_module(module), func)(argv[1:]))  # noqa: E731
    else:
        path = ROOT / argv[1]
        assert path.is_file(), f"{argv[1]}: no such file"
        monkeypatch.setattr(sys, "argv", [str(path), *argv[2:]])
        monkeypatch.syspath_prepend(str(path.parent))
        monkeypatch.syspath_prepend(str(ROOT))
        target = lambda: runpy.run_path(str(path), run_name="__main__")  # noqa: E731
    try:
        target()
    except _Parsed:
        return 0
    except SystemExit as exc:
        return 0 if exc.code in (None, 0) else int(exc.code) if isinstance(exc.code, int) else 1
    finally:
        monkeypatch.undo()
    raise AssertionError(f"{' '.join(argv)}: ran to its end without parsing arguments")


def _check_command(words: list[str], monkeypatch: pytest.MonkeyPatch, capsys) -> int:
    """Check one project command; returns how many parsers accepted it."""
    cmd = shlex.join(words)
    if words[0] == "make":
        assign = [w for w in words[1:] if "=" in w]
        targets = [w for w in words[1:] if "=" not in w]
        n = 0
        for target in targets:
            run = subprocess.run(
                ["make", "-n", "--no-print-directory", "-C", str(ROOT), target, *assign],
                capture_output=True,
                text=True,
            )
            assert run.returncode == 0, f"{cmd}: {run.stderr.strip()}"
            recipe = [ln for ln in run.stdout.splitlines() if re.match(r"^\S*python \S+\.py", ln)]
            for ln in recipe:
                n += _check_command(["python", *shlex.split(ln)[1:]], monkeypatch, capsys)
            n += not recipe  # `make test`: the target exists and expands
        return n
    if words[0] in ("python", "python3"):
        words[0] = "python"
    status = _parse_only(words, monkeypatch)
    out = capsys.readouterr()
    assert status == 0, f"{cmd}: exit status {status}\n{out.err[-2000:]}"
    if "--help" in words or "-h" in words:
        assert "usage" in out.out.lower(), f"{cmd}: no help printed"
    return 1


def _run_shell(b: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    project = [c for c in _commands(b.code) if _PROJECT.match(" ".join(c))]
    with _at(tmp_path):
        checked = sum(_check_command(c, monkeypatch, capsys) for c in project)
    assert checked >= len(project)


# ------------------------------------------------------------------------------ the test
@pytest.mark.parametrize("block", [_param(b) for b in BLOCKS if b.lang in RUN])
def test_doc_block_runs(block: Block, tmp_path, monkeypatch, capsys):
    if block.skip:
        pytest.skip(f"{block.id}: {block.skip}")
    if block.setup:
        with _at(tmp_path):
            for words in _commands(block.setup):
                cmd = shlex.join(words)
                if words[0] in _ENTRY_POINTS:
                    module = _ENTRY_POINTS[words[0]].split(":")[0]
                    words = [sys.executable, "-m", module, *words[1:]]
                env = {**os.environ, "PYTHONPATH": str(ROOT)}
                run = subprocess.run(words, capture_output=True, text=True, env=env)
                assert run.returncode == 0, f"setup {cmd}: {run.stderr[-2000:]}"
    if block.lang == "python":
        _run_python(block, tmp_path)
    else:
        _run_shell(block, tmp_path, monkeypatch, capsys)


@pytest.mark.parametrize(
    "words",
    [
        ["torchgpvi", "train", "pendulum", "--episodes", "2", "--no-such-flag"],
        ["torchgpvi", "train", "pendulum", "--agent.no_such_setting", "1"],
        ["torchgpvi", "no-such-command"],
        ["python", "benchmarks/soak.py", "--no-such-flag"],
        ["python", "scripts/no_such_script.py"],
        ["make", "no-such-target"],
        ["make", "train", "ARGS=--no-such-flag"],
    ],
    ids=lambda w: " ".join(w),
)
def test_a_command_the_code_no_longer_takes_fails(words, tmp_path, monkeypatch, capsys):
    with _at(tmp_path), pytest.raises(AssertionError):
        _check_command(words, monkeypatch, capsys)
