"""Atomic file writes: write a temporary sibling, then ``os.replace`` it into place, so a reader
(or a rerun after a kill) sees the old file or the complete new one, never a partial file."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """``with atomic_open(p, "wb") as f: ...`` — ``p`` appears only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def move_aside(folder: str | os.PathLike, quarantine: str | os.PathLike, reason: str) -> Path:
    """Move ``folder`` (whose contents cannot be trusted) to
    ``<quarantine>/<folder name>-<time>-<pid>/`` and add a ``reason.txt``: kept for inspection,
    never deleted, and out of the way of the work that replaces it. Returns the new place."""
    import time

    folder = Path(folder)
    stamp = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
    dest = Path(quarantine) / f"{folder.name}-{stamp}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.replace(folder, dest)
    atomic_write_text(dest / "reason.txt", reason + "\n")
    return dest
