"""``torchgpvi --version``: the version in ``pyproject.toml``, the package's ``__version__`` and
the CHANGELOG's latest release agree; the library ships no repository tooling."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import torchgpvi
from torchgpvi import cli

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = (ROOT / "pyproject.toml").read_text()  # tomllib is Python 3.11+; 3.10 is supported
VERSION = re.search(r'^version = "([^"]+)"$', PYPROJECT, re.M).group(1)


def test_python_m_torchgpvi_prints_the_version_of_pyproject():
    out = subprocess.run(
        [sys.executable, "-m", "torchgpvi", "--version"],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    assert out == f"torchgpvi {VERSION}\n"
    assert torchgpvi.__version__ == VERSION


def test_the_changelog_s_latest_release_is_the_version():
    headings = re.findall(
        r"^## \[([^\]]+)\](?: - (\d{4}-\d{2}-\d{2}))?$", (ROOT / "CHANGELOG.md").read_text(), re.M
    )
    assert headings[0] == ("Unreleased", "")
    released = headings[1:]
    assert released[0][0] == VERSION
    assert all(date for _, date in released)  # every release has a date
    dates = [date for _, date in released]
    assert dates == sorted(dates, reverse=True)  # newest first


def test_outside_a_checkout_the_installed_metadata_names_the_version(tmp_path, monkeypatch):
    monkeypatch.setattr(torchgpvi, "__file__", str(tmp_path / "site" / "torchgpvi" / "__init__.py"))
    monkeypatch.setattr(metadata, "version", lambda name: "9.8.7")
    assert cli.version() == "9.8.7"

    def missing(name: str) -> str:
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)
    assert cli.version() == VERSION


def test_no_library_module_imports_the_repository_tooling():
    # the wheel holds the package only: scripts/ and benchmarks/ stay in the repository
    assert '[tool.setuptools.packages.find]\ninclude = ["torchgpvi*"]\n' in PYPROJECT
    offenders = []
    for path in sorted((ROOT / "torchgpvi").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):  # imports inside functions count
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                if name.split(".")[0] in ("benchmarks", "scripts"):
                    offenders.append(f"{path.relative_to(ROOT)}: {name}")
    assert offenders == []
    assert not (ROOT / "torchgpvi/_bench.py").exists()
    assert not (ROOT / "torchgpvi/experiments/doc_blocks.py").exists()
