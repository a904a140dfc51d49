"""Atomic file writes: write a temporary sibling, then ``os.replace`` it into place, so a reader
(or a rerun after a kill) sees the old file or the complete new one, never a partial file.

A process killed with SIGKILL leaves its temporary sibling (``.<name>.<random>.tmp-<pid>``), as
it leaves the temporary folders of the data layer (``.<root>.tmp-<pid>``,
``.tmp-pairs-...-<pid>``): :func:`sweep_stale_temps` removes those of processes that are gone
(each command's job calls it on the caches, :mod:`oca_bench.__main__`)."""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """``with atomic_open(p, "wb") as f: ...`` — ``p`` appears only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp-{os.getpid()}"
    )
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


# ---------------------------------------------------------------------------- stale temps

log = logging.getLogger(__name__)

STALE_AFTER_S = 30 * 60  # a temp untouched this long, of a process that is gone, is stale
# the temporary names of this package: ``.<name>.<random>.tmp-<pid>`` (atomic_open, before:
# ``.<name>.<random>.tmp``), ``.<name>.tmp-<pid>`` / ``.<name>.stale-<pid>`` (synthetic data),
# ``.tmp-pairs-<fmt>-<key>-<pid>`` (the pair index); the pid, where there, is the owner's
TEMP_NAME = re.compile(r"^\.(?:.+?\.(?:tmp|stale)|tmp-.+?)(?:-(?P<pid>\d+))?$")
KEEP_DIRS = ("quarantine",)  # kept for inspection: never swept


def temp_owner(name: str) -> int | None:
    """The pid a temporary name carries (``.model.pt.x1y2.tmp-4242`` -> 4242), or None (a temp
    name without one, or not a temporary name: see :func:`is_temp_name`)."""
    m = TEMP_NAME.match(name)
    return int(m["pid"]) if m and m["pid"] else None


def is_temp_name(name: str) -> bool:
    """Whether ``name`` is one of this package's temporary names (:data:`TEMP_NAME`)."""
    return TEMP_NAME.match(name) is not None


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this machine (one of another user counts)."""
    if pid <= 0:
        return True  # not a pid we could own: never treated as gone
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _last_change(path: Path) -> float:
    """The newest mtime of ``path`` and (a folder) of everything under it, links not followed."""
    newest = path.lstat().st_mtime
    if path.is_dir() and not path.is_symlink():
        for dirpath, dirnames, filenames in os.walk(path):
            for n in dirnames + filenames:
                try:
                    newest = max(newest, os.lstat(os.path.join(dirpath, n)).st_mtime)
                except OSError:
                    continue
    return newest


def is_stale(path: Path, now: float, min_age_s: float) -> bool:
    """A temporary file or folder nobody writes any more: untouched for ``min_age_s`` (itself
    and everything in it) and its owner, where the name carries one, gone. A live process's
    temp is never stale (its pid is alive); the age guards the temps of processes this machine
    cannot see (another host on a shared disk) and those whose name carries no pid."""
    owner = temp_owner(path.name)
    if owner is not None and (owner == os.getpid() or pid_alive(owner)):
        return False
    try:
        return now - _last_change(path) >= min_age_s
    except OSError:
        return False  # gone meanwhile


def sweep_stale_temps(
    folders: list[str | os.PathLike],
    min_age_s: float = STALE_AFTER_S,
    now: float | None = None,
    depth: int = 3,
) -> int:
    """Remove the stale temporary files and folders (:func:`is_stale`) under ``folders``, at
    most ``depth`` folders down (the caches' temps sit at most two down:
    ``cache/stages/<key>/.model.pt.*.tmp-<pid>``; the pair index's fragment files are not
    walked); absent folders are skipped, ``quarantine`` folders and symlinks not entered.
    Returns how many were removed. Nothing but temporary names is ever touched."""
    now = time.time() if now is None else now
    removed = 0
    for top in folders:
        top_depth = str(top).rstrip(os.sep).count(os.sep)
        for dirpath, dirnames, filenames in os.walk(top):
            here = Path(dirpath)
            level = dirpath.rstrip(os.sep).count(os.sep) - top_depth  # top: 0
            for name in [*filenames, *dirnames]:
                p = here / name
                if not is_temp_name(name) or not is_stale(p, now, min_age_s):
                    continue
                try:
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
                except FileNotFoundError:
                    continue  # another command swept it first
                except OSError as e:  # not ours to remove (permissions): left, said once
                    log.warning("could not remove the stale temporary %s: %s", p, e)
                    continue
                removed += 1
                log.debug("removed stale temporary %s", p)
            # never descend into temps (swept or kept whole), quarantine, or below ``depth``
            deeper = level + 1 < depth
            dirnames[:] = [
                d for d in dirnames if deeper and not is_temp_name(d) and d not in KEEP_DIRS
            ]
    return removed
