"""The test suite's shared helper modules (``toy_batch``, ``e2e_utils``) live in this folder:
put it on ``sys.path`` for the tests in every subfolder, whatever pytest's import mode."""

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

# A developer's exported MLflow server must not receive the suite's runs, and the configs
# composed here must see the default SQLite store: clear it for the whole session (subprocesses
# inherit the cleaned environment).
import os  # noqa: E402

os.environ.pop("MLFLOW_TRACKING_URI", None)

import signal  # noqa: E402

import pytest  # noqa: E402

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Each test leaves SIGINT and SIGTERM (and the blocked signals) as it found them.
    Lightning sets SIGINT to SIG_IGN when a fit ends in KeyboardInterrupt (an in-process
    interrupt test does that) and never restores it; a subprocess started later by the same
    worker inherits the ignored SIGINT, Python then installs no KeyboardInterrupt handler, and
    a Ctrl-C test's process runs to the end (exit 0)."""
    before = {s: signal.getsignal(s) for s in _SIGNALS}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])  # the blocked set, unchanged
    yield
    for s, handler in before.items():
        if handler is not None and signal.getsignal(s) is not handler:
            signal.signal(s, handler)
    if signal.pthread_sigmask(signal.SIG_BLOCK, []) != mask:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
