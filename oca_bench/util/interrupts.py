"""SIGTERM as an interrupt: ``with sigterm_interrupts(): ...`` turns SIGTERM (a cluster's
pre-emption, ``kill``, a stopped container) into :class:`Terminated`, a ``KeyboardInterrupt``,
so the same clean-up runs as for Ctrl-C: the stage or evaluation in progress and the parent run
end KILLED instead of staying RUNNING, and nothing half-written is kept (atomic writes).
Lightning's own SIGTERM handler, installed during ``fit``, calls this one after its own.
Outside the main thread the block runs unchanged (signals reach only the main thread).

Inside the block Ctrl-C (SIGINT) is Python's ``KeyboardInterrupt`` as ever, and both signals
are recorded (:func:`received`): Lightning turns an interrupt during ``fit`` into
``SystemExit(1)``, and the command line (``python -m oca_bench``) still tells it from another
exit and prints :func:`interrupted_message`, one line, instead of a traceback (exit code 1).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_received: list[str] = []  # the signals that interrupted a sigterm_interrupts block, in order


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM."""


def _raise(signum, frame):
    name = signal.Signals(signum).name
    _received.append(name)
    raise Terminated(f"received signal {name}")


def _interrupt(signum, frame):
    _received.append(signal.Signals(signum).name)
    raise KeyboardInterrupt


def raise_if_swallowed() -> None:
    """Raise :class:`Terminated` again where a signal of a :func:`sigterm_interrupts` block
    was recorded but its exception did not end the work: code it landed in swallowed it (a
    ``__del__`` or a weakref callback prints "Exception ignored" and goes on). Called where a
    run would end FINISHED (:meth:`oca_bench.tracking.tracker.Tracker.lifecycle`), so such a
    run ends KILLED and the command exits 1 instead of carrying on as if no signal came; an
    exception that did propagate never reaches this point."""
    if _received:
        raise Terminated(f"received signal {_received[-1]}")


def received() -> str | None:
    """The name of the last signal (``SIGTERM``, ``SIGINT``) that interrupted a
    :func:`sigterm_interrupts` block of this process, or None."""
    return _received[-1] if _received else None


def interrupted_message(exc: BaseException | None = None) -> str:
    """The one line the command line prints when interrupted: which signal (the recorded one;
    else SIGTERM for a :class:`Terminated`, SIGINT for another ``KeyboardInterrupt``), what
    became of the runs, how to go on."""
    name = received() or ("SIGTERM" if isinstance(exc, Terminated) else "SIGINT")
    return (
        f"interrupted ({name}): the runs in progress are marked KILLED; rerun the same command "
        "to resume"
    )


_HELD = (signal.SIGTERM, signal.SIGINT)


@contextmanager
def deferred() -> Iterator[None]:
    """SIGTERM and SIGINT held back while the block runs and delivered when it ends, each once,
    to the handlers the block found (a Python handler then raises as ever; the default action
    ends the process): for the write that ends a run, which a second signal would cut off
    and leave RUNNING. A worker pool does send one: when one of its processes dies of the
    first SIGTERM, ``concurrent.futures`` terminates the others, which are writing their runs'
    KILLED. A signal whose handler was not set from Python is not held. Outside the main thread
    (where Python runs no handler) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    before = {}
    for s in _HELD:
        if signal.getsignal(s) is not None:
            before[s] = signal.signal(s, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(held):
            signal.raise_signal(s)


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise)
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is signal.default_int_handler:  # Python's own: record it, same behaviour
        signal.signal(signal.SIGINT, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        if previous_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, previous_int)
