"""Change events: a GP tells the caches built on it what changed, so none has to diff contents.

Every change of a :class:`~torchgpvi.gp.GaussianProcess` (and so of an
:class:`~torchgpvi.gp.OnlineGP`, whose changes all go through its GP) is announced to its
listeners as one :class:`Change`, synchronously, in the thread that made it:

==================  ===========================================================================
``"append"``        ``count`` points were appended after the existing ones
``"evict"``         the ``count`` oldest points were removed
``"targets"``       the targets changed, the inputs did not
``"hyperparameters"``  new hyperparameters (``set_hyperparameters``, ``fit``, ``load_state_dict``)
``"reset"``         the data were replaced wholesale (``set_train_data``, a device/dtype move)
==================  ===========================================================================

Listeners are held weakly when they are bound methods, so a cache that is dropped stops
listening by itself.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

__all__ = ["Change", "ChangeKind", "ChangeSource", "Listeners"]

ChangeKind = Literal["append", "evict", "targets", "hyperparameters", "reset"]


@dataclass(frozen=True)
class Change:
    """One change of a GP.

    Attributes:
        kind: what changed (see the module docs).
        count: points appended (``"append"``) or evicted (``"evict"``); 0 otherwise.
    """

    kind: ChangeKind
    count: int = 0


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

    def _emit(self, kind: ChangeKind, count: int = 0) -> None:
        self._listeners().emit(Change(kind, count))
