"""The learner process's outbox: a pipe whose reads never block the owner on half a message.

A :class:`multiprocessing.Queue` read (``get(timeout=...)``) waits ``timeout`` only for the
*first* byte: once a message has begun to arrive, it blocks until the whole message is there.
A learner that is stopped (SIGSTOP) or dies while its feeder thread is writing a publication
(tens to hundreds of kB, more than the pipe holds) could leave its owner blocked for ever, in
``close()`` or in the next adoption; and because the owner holds the queue's writing end too,
a dead writer never gave it end-of-file. (Found as a Ctrl-C of ``torchgpvi train pendulum
--realtime`` that never exited, about once in eight runs on a loaded machine.)

This channel is a one-way :func:`multiprocessing.Pipe` instead:

* :class:`Sender`, in the learner process: ``put`` never blocks; a daemon thread sends.
* :class:`Receiver`, in the owner: a daemon thread does the blocking reads and hands complete
  messages to a local queue, so :meth:`Receiver.get` waits at most its ``timeout``. The owner
  closes its copy of the writing end once the process has started (:meth:`Receiver.started`),
  so a learner that dies mid-message gives end-of-file, and the reading thread ends.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

__all__ = ["Receiver", "Sender", "pipe"]

_END = object()


def pipe(ctx: Any) -> tuple[Receiver, Any]:
    """A one-way channel of the multiprocessing context ``ctx``: the owner's
    :class:`Receiver` and the writing :class:`~multiprocessing.connection.Connection` to give
    to the process (it wraps it in a :class:`Sender`)."""
    reader, writer = ctx.Pipe(duplex=False)
    return Receiver(reader, writer), writer


class Sender:
    """The learner's end: ``put(msg)`` queues ``msg`` and returns; a daemon thread sends the
    messages in order. Sending stops quietly when the owner is gone (a broken pipe)."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._send, name="torchgpvi-sender", daemon=True)
        self._thread.start()

    def _send(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is _END:
                return
            try:
                self._conn.send(msg)
            except OSError:  # the owner closed its end or died
                return

    def put(self, msg: Any) -> None:
        """Queue ``msg`` for sending (never blocks)."""
        self._queue.put(msg)

    def close(self, timeout: float | None = None) -> None:
        """Send what is queued, then stop (waits at most ``timeout`` s for the sending)."""
        self._queue.put(_END)
        self._thread.join(timeout)


class Receiver:
    """The owner's end: :meth:`get` returns a complete message or ``None`` within its
    ``timeout``, whatever state the process is in."""

    def __init__(self, reader: Any, writer: Any) -> None:
        self._reader = reader
        self._writer: Any = writer
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._ended = False
        self._thread: threading.Thread | None = None

    def started(self) -> None:
        """The process has its copy of the writing end: close the owner's (so that the
        process's death reads as end-of-file) and start reading."""
        self._writer.close()
        self._thread = threading.Thread(target=self._read, name="torchgpvi-receiver", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while True:
                self._queue.put(self._reader.recv())
        except Exception:  # EOF (the process ended), a closed end, or a message that does not
            pass  # unpickle: each is the end of this channel
        finally:
            self._reader.close()  # here, not in close(): never under a read in progress
            self._queue.put(_END)

    @property
    def ended(self) -> bool:
        """Whether the writing end is gone and every message before that was returned."""
        return self._ended

    def get(self, timeout: float | None) -> Any:
        """The next message; ``None`` if none came within ``timeout`` s (``None`` or ``<= 0``:
        do not wait) or the process's end was reached."""
        if self._ended:
            return None
        try:
            if timeout is None or timeout <= 0:
                msg = self._queue.get_nowait()
            else:
                msg = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None
        if msg is _END:
            self._ended = True
            return None
        return msg

    def close(self) -> None:
        """Close the owner's copy of the writing end (idempotent). The reading end is closed
        by the reading thread when the process's end of the pipe is gone (the owner closes
        the process before this), or here if reading never started."""
        if not self._writer.closed:
            self._writer.close()
        if self._thread is None and not self._reader.closed:
            self._reader.close()
