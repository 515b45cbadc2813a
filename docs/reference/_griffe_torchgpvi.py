"""A griffe extension for the API reference: reads the docstring habits of torchgpvi.

The docstrings are Google style, with habits from Sphinx that Google style (and so mkdocstrings)
lacks; this extension translates them before mkdocstrings renders a docstring, so the source
stays as written (it reads the same in ``help()``) and the reference still checks every name:

* Sphinx roles (``:class:`~torchgpvi.gp.GaussianProcess```, ``:func:`rollout```,
  ``:meth:`Logger.record```) become autorefs cross-references. A name is resolved in the scope of
  the object whose docstring holds it (its members, its module's imports, its parents), then to
  the object's canonical path. A name inside torchgpvi becomes a link, so a name the reference
  does not document fails the strict build; a name outside it (``torch.Tensor``), private to it
  or found in no scope (a mixin's ``:meth:`act```) stays code.
* Two reST habits: ``text::`` before a literal block reads ``text:``, an escaped space after
  inline code is dropped.
* Grouped arguments: an ``Args:`` entry ``low, high: bounds`` documents each name; it becomes
  one entry per name with the same description, so each is checked against the signature.

Loaded by ``mkdocs.yml`` (``plugins.mkdocstrings.handlers.python.options.extensions``).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|attr|data|exc|obj|const):`(~?)([^`<>]+)`")
_ARGS_HEADER = re.compile(r"^(\s*)(Args|Arguments|Parameters|Keyword Args|Keyword Arguments):\s*$")
_NAME = r"\*{0,2}\w+"
_GROUP = re.compile(rf"^({_NAME}(?:\s*,\s*{_NAME})+)\s*(\([^)]*\))?\s*:(.*)$")
_LITERAL = re.compile(r"(\S)::(\n[ \t]*\n)")  # "text::" before a literal block reads "text:"
_ESCAPED_SPACE = re.compile(r"`\\ ")  # "``Wrapper``\\ s" reads "``Wrapper``s"
_PACKAGE = "torchgpvi"


def _is_private(path: str) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in path.split("."))


class TorchgpviDocstrings(griffe.Extension):
    """Translates roles and grouped arguments in every docstring of the loaded package."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.path != _PACKAGE:
            return
        self._collection = loader.modules_collection
        self._visit(pkg)

    def _visit(self, obj: griffe.Object) -> None:
        if obj.docstring is not None:
            text = _split_grouped_args(obj.docstring.value)
            text = _LITERAL.sub(r"\1:\2", _ESCAPED_SPACE.sub("`", text))
            obj.docstring.value = _ROLE.sub(lambda m: self._crossref(obj, m), text)
        for member in obj.members.values():
            if not member.is_alias:
                self._visit(member)

    def _canonical(self, path: str) -> str | None:
        """The canonical path of ``path``, or of its nearest documented parent (mkdocstrings
        renders only objects with a docstring: an attribute named in an ``Attributes:`` section
        links to the class that documents it)."""
        try:
            obj = self._collection[path]
            while obj.docstring is None and obj.parent is not None:
                obj = obj.parent
            return obj.canonical_path
        except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None

    def _resolve(self, obj: griffe.Object, target: str) -> str:
        if target.split(".")[0] == _PACKAGE:
            return self._canonical(target) or target
        head, _, rest = target.partition(".")
        scope: griffe.Object | None = obj
        while scope is not None:
            try:
                inherited = scope.is_class and head in scope.all_members
                path = scope.all_members[head].path if inherited else scope.resolve(head)
            except griffe.NameResolutionError:
                scope = scope.parent
                continue
            full = f"{path}.{rest}" if rest else path
            return self._canonical(full) or full
        return target

    def _crossref(self, obj: griffe.Object, match: re.Match[str]) -> str:
        role, short, target = match.groups()
        target = target.strip()
        title = target.rsplit(".", 1)[-1] if short else target
        if role in ("func", "meth"):
            title += "()"
        path = self._resolve(obj, target)
        if path.split(".")[0] != _PACKAGE or _is_private(path):
            return f"`{title}`"
        return f"[`{title}`][{path}]"


def _split_grouped_args(text: str) -> str:
    lines = text.split("\n")
    out: list[str] = []
    i, indent = 0, None  # indent: that of the entries of the current Args section
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        header = _ARGS_HEADER.match(line)
        if header:
            indent = None
            out.append(line)
            i += 1
            continue
        width = len(line) - len(line.lstrip())
        if stripped and indent is None and out and _ARGS_HEADER.match(out[-1]):
            indent = width
        elif stripped and indent is not None and width < indent:
            indent = None  # the section ended
        if indent is None or not stripped or width != indent:
            out.append(line)
            i += 1
            continue
        entry, j = stripped, i + 1
        while ":" not in entry and entry.endswith(",") and j < len(lines):  # a wrapped name list
            entry += " " + lines[j].strip()
            j += 1
        group = _GROUP.match(entry)
        if group is None:
            out.append(line)
            i += 1
            continue
        names, annotation, description = group.groups()
        k = j
        while k < len(lines) and (
            not lines[k].strip() or len(lines[k]) - len(lines[k].lstrip()) > indent
        ):
            k += 1
        while k > j and not lines[k - 1].strip():
            k -= 1
        body = lines[j:k]
        suffix = f" {annotation}:{description}" if annotation else f":{description}"
        for name in re.split(r"\s*,\s*", names):
            out.append(" " * indent + name + suffix)
            out.extend(body)
        i = k
    return "\n".join(out)
