"""Ctrl-C that is never lost inside a C callback.

soundfile reads and writes in-memory FLAC (a shard's fields) through cffi callbacks into Python
(``vio_read``, ``vio_write``, ``vio_tell``). A ``KeyboardInterrupt`` raised inside one of them is
printed as "Exception ignored from cffi callback" and dropped: the build went on to finish with
exit status 0, or failed later on an ``assert written == len(data)`` with a traceback (measured:
12 of 48 interrupts of a 1-worker shard build). :func:`sigint_deferred` holds a SIGINT that
arrives during such a call and raises it right after, in Python code, where the stage turns it
into its one-line "Interrupted" message.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["sigint_deferred"]


@contextmanager
def sigint_deferred() -> Iterator[None]:
    """Run the block with SIGINT held: one that arrives is raised as ``KeyboardInterrupt`` when the
    block ends. A no-op outside the main thread, and where SIGINT has a handler other than
    Python's default (a worker that ignores it, a caller's own handler)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt
