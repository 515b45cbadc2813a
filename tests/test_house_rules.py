"""House rules that a reader can check by counting: no function or method in ``torchgpvi/`` is
over :data:`MAX_FUNCTION_LINES` lines (``def`` line to last line, decorators excluded, docstring
included)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "torchgpvi"

MAX_FUNCTION_LINES = 100

KNOWN_LONG: frozenset[str] = frozenset(
    {
        # Being shortened in its own change (issue "One Q, one owner per cache"); the
        # integrator empties this set once that lands.
        "torchgpvi/agent.py::OnlineValueIteration.__init__",
    }
)
"""Functions allowed over the limit for now, as ``<path>::<qualified name>``."""


def _functions(tree: ast.AST) -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """Every function and method of ``tree`` with its qualified name (``Class.method``,
    ``outer.inner``)."""
    out: list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((prefix + child.name, child))
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(tree, "")
    return out


def long_functions(limit: int = MAX_FUNCTION_LINES) -> dict[str, int]:
    """``<path>::<qualified name>`` -> line count of every function over ``limit`` lines."""
    found = {}
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        rel = path.relative_to(ROOT.parent).as_posix()
        for name, node in _functions(tree):
            lines = node.end_lineno - node.lineno + 1  # type: ignore[operator]
            if lines > limit:
                found[f"{rel}::{name}"] = lines
    return found


def test_no_function_is_over_the_limit():
    over = {k: v for k, v in long_functions().items() if k not in KNOWN_LONG}
    listing = "\n".join(f"  {k}: {v} lines" for k, v in sorted(over.items(), key=lambda kv: -kv[1]))
    assert not over, f"functions over {MAX_FUNCTION_LINES} lines (split them):\n{listing}"


def test_the_allow_list_names_only_functions_that_are_still_long():
    """An entry whose function was shortened (or renamed) must leave the list."""
    stale = KNOWN_LONG - set(long_functions())
    assert not stale, f"no longer over {MAX_FUNCTION_LINES} lines, remove from KNOWN_LONG: {stale}"


def test_the_counter_sees_methods_nested_functions_and_their_length():
    src = "class A:\n    def f(self):\n        def g():\n            pass\n" + "        x = 1\n" * 3
    names = {name: n.end_lineno - n.lineno + 1 for name, n in _functions(ast.parse(src))}
    assert names == {"A.f": 6, "A.f.g": 2}
