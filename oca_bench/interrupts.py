"""SIGTERM as an interrupt: ``with sigterm_interrupts(): ...`` turns SIGTERM (a cluster's
pre-emption, ``kill``, a stopped container) into :class:`Terminated`, a ``KeyboardInterrupt``,
so the same clean-up runs as for Ctrl-C: the stage or evaluation in progress and the parent run
end KILLED instead of staying RUNNING, and nothing half-written is kept (atomic writes).
Lightning's own SIGTERM handler, installed during ``fit``, calls this one after its own.
Outside the main thread the block runs unchanged (signals reach only the main thread)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM."""


def _raise(signum, frame):
    raise Terminated(f"received signal {signal.Signals(signum).name}")


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
