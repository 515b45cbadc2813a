"""The documentation site, API reference included, builds without a warning (what `make docs` runs).

A docstring that mkdocstrings cannot parse (an argument not in the signature, a missing type) or
that names an object the reference does not document fails ``mkdocs build --strict``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

MISSING = "the docs extra is not installed: pip install -e '.[docs]'"
pytest.importorskip("mkdocs", reason=MISSING)
pytest.importorskip("mkdocstrings_handlers.python", reason=MISSING)


def test_docs_build_strict_without_warnings(tmp_path):
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-6000:]
    assert "WARNING" not in log, log[-6000:]
    agent = (site / "reference" / "agent" / "index.html").read_text(encoding="utf-8")
    # Sphinx roles became links (docs/reference/_griffe_torchgpvi.py), none is left as text.
    assert 'href="../config/#torchgpvi.config.AgentConfig"' in agent
    for page in (site / "reference").rglob("*.html"):
        text = page.read_text(encoding="utf-8")
        assert ":class:`" not in text and ":func:`" not in text, page
