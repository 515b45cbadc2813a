"""Change events: a GP tells the caches built on it what changed, so none has to diff contents.

Every change of a :class:`~torchgpvi.gp.GaussianProcess` (and so of an
:class:`~torchgpvi.gp.OnlineGP`, whose changes all go through its GP) is announced to its
listeners as one :class:`Change`, synchronously, in the thread that made it:

* ``"append"``: ``count`` points were appended after the existing ones;
* ``"evict"``: the ``count`` oldest points were removed (oldest-first eviction);
* ``"remove"``: the ``count`` points at the positions ``indices`` (ascending, positions in the
  set *before* the removal) were removed; the rest keep their order;
* ``"targets"``: the targets changed, the inputs did not;
* ``"hyperparameters"``: new hyperparameters (``set_hyperparameters``, ``fit``,
  ``load_state_dict``);
* ``"reset"``: the data were replaced wholesale (``set_train_data``, a device/dtype move).

Listeners are held weakly when they are bound methods, so a cache that is dropped stops
listening by itself.

``"evict"`` and ``"remove"`` are kept apart so that the oldest-first path stays exactly what it
was (its caches shift a window, no index bookkeeping). :class:`SupportTrail` composes any sequence
of appends, evictions and removals since a baseline into "which baseline points are left, and
how many new points follow them": the one piece of bookkeeping that
:class:`~torchgpvi.gp.FixedQueries` (support columns) and
:meth:`~torchgpvi.value_iteration.NextStateModel.grid` (query rows of value support states)
share.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch

__all__ = ["Change", "ChangeKind", "ChangeSource", "Listeners", "SupportTrail"]

ChangeKind = Literal["append", "evict", "remove", "targets", "hyperparameters", "reset"]


@dataclass(frozen=True)
class Change:
    """One change of a GP.

    Attributes:
        kind: what changed (see the module docs).
        count: points appended (``"append"``), evicted (``"evict"``) or removed
            (``"remove"``); 0 otherwise.
        indices: ``"remove"`` only: the ``count`` removed positions, ascending, in the set
            before the removal (host integers); ``()`` otherwise.
    """

    kind: ChangeKind
    count: int = 0
    indices: tuple[int, ...] = ()


Listener = Callable[[Change], None]


class Listeners:
    """The listeners of one GP: ``add``, ``remove``, ``emit``."""

    def __init__(self) -> None:
        self._refs: list[Callable[[], Listener | None]] = []

    def add(self, listener: Listener) -> None:
        """Call ``listener(change)`` on every change (bound methods are held weakly)."""
        if hasattr(listener, "__self__") and hasattr(listener, "__func__"):
            self._refs.append(weakref.WeakMethod(listener))  # type: ignore[arg-type]
        else:
            self._refs.append(lambda: listener)

    def remove(self, listener: Listener) -> None:
        """Stop calling ``listener`` (a no-op if it was not added)."""
        self._refs = [r for r in self._refs if r() not in (None, listener)]

    def emit(self, change: Change) -> None:
        """Tell every live listener about ``change``; forget the dead ones."""
        for ref in list(self._refs):
            fn = ref()
            if fn is not None:
                fn(change)
        self._refs = [r for r in self._refs if r() is not None]

    def __len__(self) -> int:
        return sum(r() is not None for r in self._refs)

    # a copy of a GP is a new object: nothing that listened to the original listens to it
    def __getstate__(self) -> dict[str, object]:
        return {"_refs": []}

    def __deepcopy__(self, memo: dict) -> Listeners:
        return Listeners()


class ChangeSource:
    """Mixin for objects that announce their changes: ``add_listener``, ``remove_listener``."""

    def _listeners(self) -> Listeners:
        # created on first use, in the instance dict (also for nn.Modules)
        return self.__dict__.setdefault("_change_listeners", Listeners())

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(change)`` after every change (bound methods are held weakly, so a
        dropped cache stops listening by itself)."""
        self._listeners().add(listener)

    def remove_listener(self, listener: Listener) -> None:
        """Stop calling ``listener``."""
        self._listeners().remove(listener)

    def _emit(self, kind: ChangeKind, count: int = 0, indices: tuple[int, ...] = ()) -> None:
        self._listeners().emit(Change(kind, count, indices))


class SupportTrail:
    """What happened to a support set since a baseline of ``n`` points, from its change events.

    The set is always the surviving baseline points, in their order, followed by the surviving
    points appended since, in theirs (appends go at the end; evictions and removals keep the
    order of the rest). The trail records the origin of every current point (CPU integers:
    ``0 .. n-1`` for baseline points, ``>= n`` for new ones), so a cache of the baseline needs
    to drop the baseline points that are gone and add the new ones at the end.

    An ``"evict"`` that reaches points appended since the baseline, a removal position out of
    range or a ``"reset"`` makes the trail :attr:`stale` (rebuild the cache); other kinds are
    ignored (new hyperparameters are the cache's own business).

    Args:
        n: baseline size.
    """

    def __init__(self, n: int) -> None:
        self.baseline = n
        self.stale = False
        self._order = torch.arange(n)  # origins of the current points
        self._next = n  # origin of the next appended point
        self._n_base = n  # baseline points still present (a prefix of _order)

    @property
    def size(self) -> int:
        """Points in the set now."""
        return int(self._order.shape[0])

    @property
    def num_new(self) -> int:
        """Points appended since the baseline that are still present (the last ones)."""
        return self.size - self._n_base

    def follow(self, change: Change) -> None:
        """Apply one change event."""
        if self.stale:
            return
        if change.kind == "append":
            new = torch.arange(self._next, self._next + change.count)
            self._order = torch.cat([self._order, new])
            self._next += change.count
        elif change.kind == "evict":
            if change.count > self._n_base:
                self.stale = True
            else:
                self._order = self._order[change.count :]
                self._n_base -= change.count
        elif change.kind == "remove":
            idx = torch.as_tensor(change.indices, dtype=torch.long)
            if idx.numel() and int(idx[-1]) >= self.size:
                self.stale = True
                return
            keep = torch.ones(self.size, dtype=torch.bool)
            keep[idx] = False
            self._order = self._order[keep]
            self._n_base -= int((idx < self._n_base).sum())
        elif change.kind == "reset":
            self.stale = True

    def kept(self) -> torch.Tensor:
        """``n_kept`` baseline positions still present, ascending (CPU ``long``)."""
        return self._order[: self._n_base]

    def removed(self) -> torch.Tensor:
        """Baseline positions that are gone, ascending (CPU ``long``)."""
        gone = torch.ones(self.baseline, dtype=torch.bool)
        gone[self.kept()] = False
        return torch.arange(self.baseline)[gone]

    def removed_oldest(self) -> int | None:
        """``r`` if exactly the ``r`` oldest baseline points are gone (0: none), else ``None``."""
        n, kept = self.baseline, self._n_base
        if kept == 0 or int(self._order[0]) == n - kept:
            return n - kept
        return None
