"""House rules that a reader can check by counting, over every module of ``torchgpvi/``:

* no function or method over :data:`MAX_FUNCTION_LINES` lines (``def`` line to last line,
  decorators excluded, docstring included);
* no module over :data:`MAX_MODULE_LINES` lines;
* at most :data:`MAX_REACH_INS` private reach-ins across modules (``obj._name`` where ``_name``
  is not defined in the module that reads it, and ``from m import _name``), each named in
  :data:`KNOWN_REACH_INS`;
* nothing outside ``torchgpvi/gp/`` reads an ``OnlineGP``'s inner ``.gp``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "torchgpvi"

MAX_FUNCTION_LINES = 100

MAX_MODULE_LINES = 550

MAX_REACH_INS = 5

KNOWN_LONG: frozenset[str] = frozenset()
"""Functions allowed over the limit, as ``<path>::<qualified name>`` (none)."""

KNOWN_REACH_INS: frozenset[str] = frozenset(
    {
        # the standard library's documented exit without teardown, in the learner process
        "torchgpvi/learning/worker.py::os._exit",
        # torch's in-place version counter of a parameter: the factor cache's key
        "torchgpvi/gp/exact.py::p._version",
        # tensorboard's SummaryWriter has no public way to flush one file writer
        "torchgpvi/logging/backends.py::self.writer._get_file_writer",
    }
)
"""The private reach-ins allowed, as ``<path>::<expression>``, each with its reason."""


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


def _defined_private_names(tree: ast.AST) -> set[str]:
    """``_names`` a module defines: functions, classes, assignments (``self._x = ...``
    included) and class-body fields."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {n for n in names if n.startswith("_")}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def reach_ins_of(tree: ast.AST, rel: str) -> set[str]:
    """The private reach-ins of one module (see the module docs), as ``<rel>::<expression>``."""
    own = _defined_private_names(tree)
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if _private(alias.name) and not (node.module or "").startswith("torchgpvi."):
                    continue  # (a private name of another package: not ours)
                if _private(alias.name):
                    found.add(f"{rel}::from {node.module} import {alias.name}")
        elif isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
            if isinstance(base, ast.Call) and ast.unparse(base.func) in ("super", "type"):
                continue
            if node.attr in own:
                continue
            found.add(f"{rel}::{ast.unparse(node)}")
    return found


def reach_ins() -> set[str]:
    out: set[str] = set()
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).as_posix()
        out |= reach_ins_of(ast.parse(path.read_text(), str(path)), rel)
    return out


def test_no_module_is_over_the_limit():
    long = {
        p.relative_to(ROOT.parent).as_posix(): n
        for p in sorted(ROOT.rglob("*.py"))
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them): {long}"


def test_private_reach_ins_across_modules_are_few_and_each_named():
    found = reach_ins()
    assert len(KNOWN_REACH_INS) <= MAX_REACH_INS
    assert found == KNOWN_REACH_INS, (
        f"new: {sorted(found - KNOWN_REACH_INS)}; gone (remove from KNOWN_REACH_INS): "
        f"{sorted(KNOWN_REACH_INS - found)}"
    )


def test_the_reach_in_counter_sees_attributes_and_imports_but_not_a_modules_own_names():
    src = (
        "from torchgpvi.gp import _secret\n"
        "class A:\n"
        "    def __init__(self):\n"
        "        self._own = 1\n"
        "    def f(self, other):\n"
        "        return other._own + other._theirs + self._x + super()._apply\n"
    )
    assert reach_ins_of(ast.parse(src), "m.py") == {
        "m.py::from torchgpvi.gp import _secret",
        "m.py::other._theirs",
    }


def test_nothing_outside_gp_reads_an_online_gps_inner_gp():
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).as_posix()
        if rel.startswith("torchgpvi/gp/"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "gp":
                found.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
    assert not found, "use OnlineGP's own methods (factor(), adopt(), ...):\n" + "\n".join(found)
