"""A data source's identity from its contents, not its location.

``fingerprint(root, cache_dir=None) -> {"sha256", "files", "bytes", "content",
"symlinks_skipped"}``: a SHA-256 over, for every regular file under ``root`` in sorted order,
its path relative to ``root``, its size, its mtime in ns and a hash of its **content**:

- files of at most :data:`SMALL_BYTES` (64 KiB: poses, intrinsics, split files, lists, json /
  yaml) are always read and hashed;
- larger files (images, depth maps, clouds) are hashed when ``cache_dir`` is given: their
  SHA-256 is kept in a sidecar, ``<cache_dir>/fingerprint-<root hash>.json``, keyed by (path,
  size, mtime_ns, ctime_ns, inode, device), so an unchanged file is not read again; a file
  whose stat key differs is read again. The ctime is in the key because a tool can restore a
  file's mtime (``touch -d``, ``os.utime``) but not its ctime. A hash taken within
  :data:`RACY_S` seconds of the file's last change is not kept (the "racy git" rule: a second
  edit inside the file system's timestamp granularity would otherwise go unseen). Without a
  ``cache_dir`` large files enter by size and mtime only (``"content": "small"``; with it,
  ``"all"``).

So a same-length edit of a pose file with its mtime put back changes the fingerprint, and with
a cache so does one of an image. Moving or copying a dataset with its mtimes (``mv``, ``cp -a``,
``rsync -a``) keeps it (its large files are read once more, then cached under the new root);
editing, touching, adding, removing or renaming any file changes it. Files and folders whose
names start with ``.`` (editor and OS litter, lock files) are left out.

The walk follows symlinks but enters every real folder once: a symlink to a folder already
walked (a loop such as ``a -> .``, or a second name for a folder) is not entered again; it
enters the digest as ``name -> first name`` (so adding, removing or re-pointing it still
changes the fingerprint), is logged and is counted in ``"symlinks_skipped"`` (a symlink to
itself too). A symlink to nothing is skipped.

Stage and evaluation keys carry this instead of the root's path (``DataRoles.identity``), and
the pair index (:mod:`.pairs`) keys its cache with it. One walk with ``os.scandir``
(``python -m oca_bench.bench fingerprint``, ``--cache`` for the sidecar): on a busy 2-core
machine about 0.5 s for 26k small files, 0.03 s for a 1000-frame layout without a cache and,
with one, 0.07 s once its 2000 images of 300 KB are hashed (1.9 s, the first time).
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

log = logging.getLogger("oca_bench.data")

SMALL_BYTES = 64 * 1024  # files up to this size are always read and hashed
RACY_S = 2.0  # a hash taken this soon after the file's last change is not cached
CACHE_VERSION = 1
HASH_WORKERS = 4  # threads that hash large files on a cache miss (hashlib releases the GIL)


class FileStat(NamedTuple):
    """One regular file found by the walk: ``path`` relative to the root, ``abspath`` to read
    it, and the stat fields of its cache key."""

    path: str
    abspath: str
    size: int
    mtime_ns: int
    ctime_ns: int
    ino: int
    dev: int

    @property
    def key(self) -> list[int]:
        return [self.size, self.mtime_ns, self.ctime_ns, self.ino, self.dev]


@dataclass
class Walk:
    """What :func:`walk` found: ``files`` (in sorted path order) and ``links`` ((path, path of
    the folder it points to) of the symlinks not entered), ``loops`` the symlinks that loop."""

    files: list[FileStat]
    links: list[tuple[str, str]]
    loops: int = 0


def walk(root: str | os.PathLike) -> Walk:
    """The regular files under ``root`` (symlinks followed, each real folder entered once, names
    starting with ``.`` left out)."""
    top = os.fspath(root)
    st = os.stat(top)
    out = Walk(files=[], links=[])
    _walk(top, "", out, {(st.st_dev, st.st_ino): ""})
    return out


def _walk(top: str, rel: str, out: Walk, seen: dict[tuple[int, int], str]) -> None:
    """Appends to ``out`` the files under ``top`` (named ``rel`` relative to the root);
    ``seen``: (device, inode) -> relative name of every folder entered so far."""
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
                st = e.stat(follow_symlinks=True)
                first = seen.get((st.st_dev, st.st_ino))
                if first is not None:
                    _skip_link(out, path, first)
                    continue
                seen[(st.st_dev, st.st_ino)] = path
                _walk(e.path, path, out, seen)
            elif e.is_file(follow_symlinks=True):
                st = e.stat(follow_symlinks=True)
                out.files.append(
                    FileStat(
                        path,
                        e.path,
                        st.st_size,
                        st.st_mtime_ns,
                        st.st_ctime_ns,
                        st.st_ino,
                        st.st_dev,
                    )
                )
        except OSError as err:  # vanished while walking, or a link to itself: not data
            if err.errno == errno.ELOOP:
                _skip_link(out, path, path)
            continue


def _skip_link(out: Walk, path: str, first: str) -> None:
    """Records a symlink that is not entered: to an ancestor (or itself) = a loop."""
    loop = first == "" or path == first or path.startswith(first + "/")
    out.links.append((path, first))
    out.loops += int(loop)
    what = "symlink loop" if loop else "symlink to a folder already walked"
    log.info("fingerprint: %s %s -> %s not entered", what, path, first or ".")


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb", buffering=0) as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _sha256_small(path: str) -> str:
    fd = os.open(path, os.O_RDONLY)
    try:
        h = hashlib.sha256()
        while chunk := os.read(fd, SMALL_BYTES + 1):
            h.update(chunk)
        return h.hexdigest()
    finally:
        os.close(fd)


def cache_file(root: str | os.PathLike, cache_dir: str | os.PathLike) -> Path:
    """The sidecar that keeps the content hashes of ``root``'s large files."""
    digest = hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:16]
    return Path(cache_dir) / f"fingerprint-{digest}.json"


def _load_cache(path: Path) -> dict[str, list]:
    """path -> [size, mtime_ns, ctime_ns, ino, dev, sha256] from a sidecar ({} if none or bad)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        log.warning("fingerprint cache %s cannot be read (%s); hashing again", path, e)
        return {}
    if not isinstance(data, dict) or data.get("version") != CACHE_VERSION:
        return {}
    files = data.get("files")
    return files if isinstance(files, dict) else {}


def _save_cache(path: Path, root: str, files: dict[str, list]) -> None:
    from oca_bench.util.atomic import atomic_write_text

    text = json.dumps({"version": CACHE_VERSION, "root": root, "files": files})
    try:
        atomic_write_text(path, text)
    except OSError as e:
        log.warning("fingerprint cache %s cannot be written (%s)", path, e)


def _hash_all(paths: list[str], fn) -> list[str | None]:
    """``fn(path)`` of each (large) file (None where it vanished), on :data:`HASH_WORKERS`
    threads when there are several."""

    def one(p: str) -> str | None:
        try:
            return fn(p)
        except OSError:
            return None

    if len(paths) < 4:
        return [one(p) for p in paths]
    with ThreadPoolExecutor(HASH_WORKERS) as pool:
        return list(pool.map(one, paths))


def content_hashes(
    root: str | os.PathLike, files: list[FileStat], cache_dir: str | os.PathLike | None
) -> dict[str, str]:
    """path -> SHA-256 of the content of the small files and, with ``cache_dir``, of the large
    ones (read only where the sidecar has no hash under the same stat key). A file that
    vanished while being read is left out."""
    out = {}
    for f in files:
        if f.size <= SMALL_BYTES:
            try:
                out[f.path] = _sha256_small(f.abspath)
            except OSError:  # vanished while walking: not part of the data
                continue
    if cache_dir is None:
        return out
    large = [f for f in files if f.size > SMALL_BYTES]
    sidecar = cache_file(root, cache_dir)
    cached = _load_cache(sidecar)
    keep: dict[str, list] = {}
    todo = []
    for f in large:
        hit = cached.get(f.path)
        if isinstance(hit, list) and len(hit) == 6 and hit[:5] == f.key:
            out[f.path] = hit[5]
            keep[f.path] = hit
        else:
            todo.append(f)
    now_ns = time.time_ns()
    for f, h in zip(todo, _hash_all([f.abspath for f in todo], _sha256_file)):
        if h is None:
            continue
        out[f.path] = h
        if now_ns - max(f.mtime_ns, f.ctime_ns) >= RACY_S * 1e9:
            keep[f.path] = [*f.key, h]
    if todo:
        log.info("fingerprint of %s: hashed %d of %d large files", root, len(todo), len(large))
    if keep != cached:
        _save_cache(sidecar, str(Path(root).resolve()), keep)
    return out


def fingerprint(root: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> dict:
    """``{"sha256": hex, "files": n, "bytes": total, "content": "all" | "small",
    "symlinks_skipped": n}`` of the files under ``root`` (module doc); ``cache_dir``: where the
    sidecar of large files' hashes lives (None: large files by size and mtime only). A
    ``FileNotFoundError`` if ``root`` is not a folder."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data root {root} is not a folder")
    found = walk(root)
    hashes = content_hashes(root, found.files, cache_dir)
    lines = [
        (f.path, f"{f.path}\0{f.size}\0{f.mtime_ns}\0{hashes.get(f.path, '')}\n")
        for f in found.files
        if f.path in hashes or (f.size > SMALL_BYTES and cache_dir is None)
    ]
    lines += [(path, f"{path}\0->\0{first}\n") for path, first in found.links]
    h = hashlib.sha256()
    for _, line in sorted(lines):
        h.update(line.encode())
    if found.links:
        log.log(
            logging.WARNING if found.loops else logging.INFO,
            "fingerprint of %s: %d symlink(s) to folders already walked not entered (%d loops)",
            root,
            len(found.links),
            found.loops,
        )
    kept = {p for p, _ in lines}
    return {
        "sha256": h.hexdigest(),
        "files": sum(1 for f in found.files if f.path in kept),
        "bytes": sum(f.size for f in found.files if f.path in kept),
        "content": "small" if cache_dir is None else "all",
        "symlinks_skipped": len(found.links),
    }
