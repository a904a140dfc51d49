"""A data source's identity from its contents, not its location.

``fingerprint(root) -> {"sha256", "files", "bytes"}``: a SHA-256 over (path relative to
``root``, size, mtime in ns) of every regular file under ``root``, in sorted order, plus the
file and byte counts. Moving or copying a dataset with its mtimes (``mv``, ``cp -a``,
``rsync -a``) keeps it; editing, adding, removing or renaming any file changes it. Files and
folders whose names start with ``.`` (editor and OS litter, lock files) are left out.

Stage and evaluation keys carry this instead of the root's path (``DataRoles.identity``),
and the pair index (:mod:`.pairs`) keys its cache with it. One walk with ``os.scandir``: about
0.2 s for a 7-Scenes-sized root of 26k files on a warm file-system cache
(``python -m oca_bench.bench fingerprint``).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def _walk(top: str, rel: str, out: list[tuple[str, int, int]]) -> None:
    try:
        entries = sorted(os.scandir(top), key=lambda e: e.name)
    except OSError:
        return
    for e in entries:
        if e.name.startswith("."):
            continue
        path = f"{rel}/{e.name}" if rel else e.name
        try:
            if e.is_dir(follow_symlinks=True):
                _walk(e.path, path, out)
            elif e.is_file(follow_symlinks=True):
                st = e.stat(follow_symlinks=True)
                out.append((path, st.st_size, st.st_mtime_ns))
        except OSError:  # vanished while walking: not part of the data
            continue


def fingerprint(root: str | os.PathLike) -> dict:
    """``{"sha256": hex, "files": n, "bytes": total}`` of the files under ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} is not a folder")
    files: list[tuple[str, int, int]] = []
    _walk(str(root), "", files)
    h = hashlib.sha256()
    for path, size, mtime in files:
        h.update(f"{path}\0{size}\0{mtime}\n".encode())
    return {"sha256": h.hexdigest(), "files": len(files), "bytes": sum(f[1] for f in files)}
