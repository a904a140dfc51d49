"""Download the public raw datasets and unpack them into the layouts our readers take.

``python -m oca_bench.data.download seven_scenes|tum|rgbd_v2|scannet [--scenes A B ...]
--root DIR [--base-url URL] [--keep-archives] [--max-unpacked-gb GB]``

What comes from where (addresses checked against public download scripts):

- ``seven_scenes`` -- Microsoft 7-Scenes, one zip per scene (chess, fire, heads, office, pumpkin,
  redkitchen, stairs) at
  ``http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/<scene>.zip``
  (``vislearn/dsacstar:datasets/setup_7scenes.py@1b0a915``,
  ``cvg/Hierarchical-Localization:hloc/pipelines/7Scenes/README.md``,
  ``TruongKhang/DeViLoc:scripts/download_7scenes.sh``). A scene zip holds ``<scene>/seq-XX.zip``
  (a second zip level, each holding ``seq-XX/frame-NNNNNN.{color.png,depth.png,pose.txt}``) and
  ``<scene>/TrainSplit.txt``, ``TestSplit.txt``. Produces ``<root>/<scene>/seq-XX/...`` and
  ``<root>/<scene>/{TrainSplit,TestSplit}.txt`` (:mod:`oca_bench.data.formats.seven_scenes`).
  Terms: Microsoft Research licence agreement, non-commercial research use only
  (https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/).
- ``tum`` -- TUM RGB-D, one tgz per sequence at
  ``https://cvg.cit.tum.de/rgbd/dataset/freiburgN/<sequence>.tgz`` (N from the sequence name;
  ``yukaii2019/monodepth2:tum_dataset/download.sh``,
  ``KwanWaiPang/MASt3R-SLAM_comment:scripts/download_tum_dynamic.sh``; the older host
  ``vision.in.tum.de`` serves the same paths). The tgz holds ``<sequence>/{rgb.txt, depth.txt,
  groundtruth.txt, rgb/, depth/, ...}``; produces ``<root>/<sequence>/...``
  (:mod:`oca_bench.data.formats.tum`). Sequences are ``rgbd_dataset_freiburg[123]_<name>``; the
  paper names none, so the default is a short set common in RGB-D mapping evaluations
  (:data:`TUM_DEFAULT`: fr1 desk, desk2, room, fr2 xyz, fr3 long_office_household).
  Terms: CC BY 4.0 (https://cvg.cit.tum.de/data/datasets/rgbd-dataset).
- ``rgbd_v2`` -- RGB-D Scenes Dataset v2 (University of Washington): two whole-dataset archives
  ``https://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2/rgbd-scenes-v2_imgs.zip`` and
  ``.../rgbd-scenes-v2_pc.zip`` (address and names in public download and extraction scripts
  found by exact-string code search, whose repositories the index does not name). Their members
  sit under a top folder ``rgbd-scenes-v2/`` (``rgbd-scenes-v2/imgs/scene_XX/NNNNN-{color,
  depth}.png``, ``rgbd-scenes-v2/pc/XX.{ply,pose,label}``: the member patterns of a public
  extractor, and the ``rgbd-scenes-v2_imgs/rgbd-scenes-v2/imgs/scene_01/`` paths of many users;
  docs/reference.md D4.4), which is stripped when present: produces
  ``<root>/imgs/scene_XX/`` and ``<root>/pc/XX.*`` (:mod:`oca_bench.data.formats.rgbd_v2`).
  ``--scenes`` picks which of scene_01 ... scene_14 to unpack; the archives are fetched whole
  once. Terms: we
  found no licence text for it (not verified on the page itself); the dataset's paper is Lai, Bo,
  Fox, "Unsupervised Feature Learning for 3D Scene Labeling", ICRA 2014 (cite it) -- check
  https://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2/ before redistributing.
- ``scannet`` -- not downloaded: ScanNet is released only to users who sign its Terms of Use and
  get the official download script from the maintainers (``ScanNet/ScanNet:README.md``). The
  command prints the steps (:func:`scannet_instructions`), including the SensReader export to
  ``<root>/sceneXXXX_XX/{color,depth,pose,intrinsic}`` that :mod:`oca_bench.data.formats.scannet`
  reads, and exits 0.

Checksums: no published checksums were found for any of these archives (searched public code;
the download pages themselves were not reachable from here), so :data:`CHECKSUMS` holds ``None``
for every official archive; a digest given there or through
``checksums=`` (``"sha256:<hex>"`` or ``"md5:<hex>"``) is verified, and a file that does not match
is moved aside (``<archive>.bad``) with a one-line :class:`ChecksumError`, never reused.

Mechanics (all under ``<root>/.downloads/``; run one download per root at a time):

- archives download to ``<archive>.part`` and are renamed to ``<archive>`` once complete. A
  ``.part`` is resumed with an HTTP ``Range`` request; a server that ignores ``Range`` (answers
  200) restarts the file from byte 0. A dropped connection is resumed up to ``retries`` times,
  then reported as an error naming the URL (run again to resume).
- an archive already present (and verified, when a digest is known) is not fetched again.
- a server answering with an HTML page (a login wall, an error page: ``Content-Type:
  text/html`` or a body starting like HTML) is a one-line error naming the URL; nothing of it is
  saved, a ``.part`` being resumed is left as it was.
- each scene is unpacked into a staging folder ``unpack-*`` and moved into place, the part that
  makes the scene visible to the readers last; ``<dataset>-<scene>.done`` is written after that.
  A scene with a marker whose paths exist is skipped. Unpacked archives are deleted unless
  ``keep_archives``.
- nothing already under the root is deleted or overwritten. A path the archive brings that is
  not there yet is moved in (a whole folder in one rename); a folder that exists (your scene
  folder with your own notes, an earlier unpack cut short) is merged into member by member; a
  file that exists with the same content is left, one with other content is *kept as yours*:
  the run goes on, a one-line warning counts and names those files, and the marker lists them,
  so moving one away and running again installs the archive's version (the archive is fetched
  again unless kept). Files you added are never touched.
- unpacked size is limited (a zip bomb check): an archive whose declared members (zip) or
  written bytes (tar, and every archive while it unpacks, nested ``seq-XX.zip`` counting
  towards their outer archive) exceed ``max_unpacked_gb`` (``--max-unpacked-gb``, default
  :data:`DEFAULT_MAX_UNPACKED_GB`, above what one of these archives should unpack to), or more
  than :data:`MAX_RATIO` times the downloaded file once past :data:`RATIO_FLOOR` bytes, is
  refused with a one-line :class:`UnpackLimitError` naming it; its staging folder is removed,
  nothing of it is moved in, and the archive is kept (raise the limit and run again).
- archive members with absolute paths, ``..`` parts or links are refused
  (:class:`UnsafeArchiveError`, naming the archive and the member); a member whose path another
  member already wrote (a duplicate, or a file where another member has a folder) is refused
  the same way (:class:`DuplicateMemberError`); an archive that turns out corrupt while
  unpacking is moved aside so that the next run downloads it again.

Errors: every failure is one line (``<prog>: error: <file or URL>: <problem>``) with exit code 1
(a usage error: exit code 2); no traceback.
"""

from __future__ import annotations

import argparse
import errno
import filecmp
import http.client
import logging
import os
import re
import shutil
import sys
import tarfile
import tempfile
import zipfile
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from urllib.error import HTTPError, URLError
from urllib.request import Request, urlopen

from tqdm.auto import tqdm

from oca_bench.util.atomic import atomic_write_text
from oca_bench.util.errors import UsageError
from oca_bench.util.keys import file_digest

log = logging.getLogger("oca_bench.data.download")

DOWNLOADS = ".downloads"
CHUNK = 1 << 20
TIMEOUT_S = 60.0
PROG = "python -m oca_bench.data.download"
GB = 10**9
DEFAULT_MAX_UNPACKED_GB = 100.0  # per downloaded archive, nested archives included
MAX_RATIO = 100  # unpacked bytes per downloaded byte beyond which an archive is a zip bomb
RATIO_FLOOR = 64 << 20  # ... checked only once this many bytes are declared or written
HTML_TYPES = ("text/html", "application/xhtml+xml")
ARCHIVE_MAGIC = (b"PK\x03\x04", b"PK\x05\x06", b"\x1f\x8b")  # zip, empty zip, gzip

SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
TUM_DEFAULT = (
    "rgbd_dataset_freiburg1_desk",
    "rgbd_dataset_freiburg1_desk2",
    "rgbd_dataset_freiburg1_room",
    "rgbd_dataset_freiburg2_xyz",
    "rgbd_dataset_freiburg3_long_office_household",
)
TUM_SEQUENCE_RE = re.compile(r"^rgbd_dataset_freiburg([123])_[a-z0-9_]+$")
RGBD_V2_SCENES = tuple(f"scene_{i:02d}" for i in range(1, 15))
RGBD_V2_ARCHIVES = ("rgbd-scenes-v2_imgs.zip", "rgbd-scenes-v2_pc.zip")

# Expected digests per archive file name ("sha256:<hex>" / "md5:<hex>"); None = none published.
CHECKSUMS: dict[str, str | None] = {
    **{f"{scene}.zip": None for scene in SEVEN_SCENES},
    **{f"{seq}.tgz": None for seq in TUM_DEFAULT},
    **{name: None for name in RGBD_V2_ARCHIVES},
}


# ----------------------------------------------------------------------------- errors


class DownloadError(Exception):
    """A download or unpack failed; the message is one line naming the URL or file."""


class ChecksumError(DownloadError):
    """A file's digest differs from the expected one (the file has been moved aside)."""


class UnsafeArchiveError(DownloadError):
    """An archive member would land outside the target folder (absolute, ``..``, a link)."""


class CorruptArchiveError(DownloadError):
    """An archive cannot be read; ``path`` is the downloaded file to blame."""

    def __init__(self, path: Path, message: str):
        self.path = Path(path)
        super().__init__(message)


class DuplicateMemberError(DownloadError):
    """Two archive members write the same path (or a file where another has a folder)."""


class UnpackLimitError(DownloadError):
    """An archive unpacks to more than the limit or the ratio allows (see :class:`UnpackBudget`)."""


class ManualDownloadError(DownloadError):
    """The dataset cannot be fetched automatically (ScanNet); the message says how to get it."""


class _Interrupted(Exception):
    """The transfer stopped early; the ``.part`` file can be resumed."""


# ----------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class DatasetInfo:
    """One dataset: official host prefix (``--base-url`` replaces it), scene names, the archives
    (paths relative to the prefix) a scene needs, and the unpacker producing our layout."""

    name: str
    base_url: str
    scenes: tuple[str, ...]  # the valid names (TUM: the default list; any matching name is valid)
    archives: Callable[[str], list[str]]
    unpack: Callable[[str, dict[str, Path], Path, int], list[str]]  # (..., staging, max bytes)
    licence: str


def _seven_scenes_archives(scene: str) -> list[str]:
    return [f"{scene}.zip"]


def _tum_archives(sequence: str) -> list[str]:
    m = TUM_SEQUENCE_RE.match(sequence)
    return [f"freiburg{m.group(1)}/{sequence}.tgz"]


def _rgbd_v2_archives(scene: str) -> list[str]:
    return list(RGBD_V2_ARCHIVES)


def _no_archives(scene: str) -> list[str]:
    return []


# ----------------------------------------------------------------------------- digests


def parse_digest(expected: str) -> tuple[str, str]:
    """``"sha256:<hex>"`` / ``"md5:<hex>"`` (or a bare 64 / 32 digit hex) -> (algorithm, hex)."""
    algo, _, hexdigest = expected.strip().lower().rpartition(":")
    if not algo:
        algo = {64: "sha256", 32: "md5"}.get(len(hexdigest), "")
    if algo not in ("sha256", "md5") or not re.fullmatch(r"[0-9a-f]+", hexdigest):
        raise ValueError(f"checksum {expected!r} is not 'sha256:<hex>' or 'md5:<hex>'")
    return algo, hexdigest


def rename_bad(path: Path) -> Path:
    """Rename a bad file to ``<name>.bad`` (replacing an older one) so it is never reused (unlike
    :func:`oca_bench.util.atomic.move_aside`, which quarantines a folder and keeps every one)."""
    bad = path.with_name(path.name + ".bad")
    os.replace(path, bad)
    return bad


def verify_file(path: Path, expected: str | None) -> None:
    """Check ``path`` against ``expected``; on a mismatch move it aside and raise
    :class:`ChecksumError`. ``None`` checks nothing."""
    if expected is None:
        return
    algo, want = parse_digest(expected)
    got = file_digest(path, algo)
    if got != want:
        bad = rename_bad(path)
        raise ChecksumError(
            f"{path}: checksum mismatch, expected {algo} {want}, got {got} (moved aside to {bad})"
        )


# ----------------------------------------------------------------------------- HTTP


def _content_range(value: str | None) -> tuple[int | None, int | None]:
    """``bytes 100-999/1000`` -> (100, 1000); ``bytes */1000`` -> (None, 1000)."""
    m = re.fullmatch(r"\s*bytes\s+(?:(\d+)-\d+|\*)/(\d+|\*)\s*", value or "")
    if m is None:
        return None, None
    start = int(m.group(1)) if m.group(1) else None
    total = int(m.group(2)) if m.group(2) != "*" else None
    return start, total


def _open(url: str, offset: int):
    """GET ``url`` (from ``offset`` with a Range header when > 0); HTTP errors other than 416
    become one-line :class:`DownloadError`s."""
    headers = {"Range": f"bytes={offset}-"} if offset else {}
    try:
        return urlopen(Request(url, headers=headers), timeout=TIMEOUT_S)
    except HTTPError as e:
        if e.code == 416 and offset:
            return e
        e.close()
        raise DownloadError(f"{url}: HTTP {e.code} {e.reason}") from None
    except (URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise DownloadError(f"{url}: {reason}") from None


def looks_like_html(head: bytes) -> bool:
    """True when the first bytes of a body are an HTML page (no zip, gzip or tar starts so)."""
    text = head[:2048].lstrip(b"\xef\xbb\xbf \t\r\n").lower()
    return text.startswith(b"<") and (
        text.startswith(b"<!doctype html") or any(t in text for t in (b"<html", b"<head", b"<body"))
    )


def _refuse_html(url: str, resp, offset: int) -> bytes:
    """The first chunk of the body; :class:`DownloadError` naming ``url`` when the server
    answered with an HTML page (``Content-Type``, unless the body from byte 0 starts like a zip
    or gzip; or the first bytes of a body from byte 0) instead of the archive. Called before
    anything is written."""
    ctype = resp.headers.get("Content-Type") or ""
    try:
        first = resp.read(CHUNK)
    except (OSError, http.client.HTTPException) as e:
        raise _Interrupted(str(e) or type(e).__name__) from None
    is_html = ctype.split(";")[0].strip().lower() in HTML_TYPES
    if is_html and offset == 0 and first.startswith(ARCHIVE_MAGIC):
        is_html = False  # a mislabelled archive: its content decides
    if is_html or (offset == 0 and looks_like_html(first)):
        what = f"Content-Type {ctype.split(';')[0].strip()}" if is_html else "an HTML body"
        raise DownloadError(
            f"{url}: got an HTML page ({what}), not the archive (a login wall or an error page?);"
            " nothing saved"
        )
    return first


def fetch_into(url: str, part: Path) -> None:
    """Bring ``part`` to the complete content of ``url``: resume it with a Range request, or
    restart it when the server answers 200 (ignoring Range) or a different range. Raises
    :class:`_Interrupted` when the transfer stops before the announced size."""
    offset = part.stat().st_size if part.is_file() else 0
    resp = _open(url, offset)
    with resp:
        if resp.status == 416:  # nothing past offset: complete if offset is the size
            _, total = _content_range(resp.headers.get("Content-Range"))
            if total == offset:
                return
            part.unlink()
            return fetch_into(url, part)
        total = None
        mode = "wb"
        if offset and resp.status == 206:
            start, total = _content_range(resp.headers.get("Content-Range"))
            if start != offset:
                log.info("%s: server sent another range; restarting", url)
                part.unlink()
                return fetch_into(url, part)
            mode = "ab"
        else:
            if offset:
                log.info("%s: server ignored the Range request; restarting from byte 0", url)
            offset = 0
            length = resp.headers.get("Content-Length")
            total = int(length) if length and length.isdigit() else None
        first = _refuse_html(url, resp, offset)
        _copy_response(resp, part, mode, offset, total, first)
    size = part.stat().st_size
    if total is not None and size != total:
        raise _Interrupted(f"connection closed at {size} of {total} bytes")


def _copy_response(
    resp, part: Path, mode: str, offset: int, total: int | None, first: bytes = b""
) -> None:
    """Stream ``first`` (the body's first chunk, already read) and the rest of the response body
    into ``part`` with a progress bar (shown only on a terminal)."""
    part.parent.mkdir(parents=True, exist_ok=True)
    with (
        open(part, mode) as f,
        tqdm(
            total=total,
            initial=offset,
            unit="B",
            unit_scale=True,
            unit_divisor=1024,
            desc=part.name.removesuffix(".part"),
            disable=None,
            leave=False,
        ) as bar,
    ):
        f.write(first)
        bar.update(len(first))
        while True:
            try:
                chunk = resp.read(CHUNK)
            except (OSError, http.client.HTTPException) as e:  # reset, timeout, short chunk
                raise _Interrupted(str(e) or type(e).__name__) from None
            if not chunk:
                return
            f.write(chunk)
            bar.update(len(chunk))


def download_file(url: str, dest: Path, expected: str | None = None, retries: int = 2) -> Path:
    """``dest`` holding the complete, verified content of ``url``.

    A ``dest`` already present is only verified. Otherwise the download goes to
    ``<dest>.part`` (resumed from its size), is renamed to ``dest`` when complete and verified
    (:func:`verify_file`). A dropped connection is resumed ``retries`` times before a
    :class:`DownloadError` that leaves the ``.part`` for the next run.
    """
    dest = Path(dest)
    if dest.is_file():
        log.info("have %s", dest.name)
        verify_file(dest, expected)
        return dest
    part = dest.with_name(dest.name + ".part")
    log.info("download %s", url)
    for attempt in range(retries + 1):
        try:
            fetch_into(url, part)
            break
        except _Interrupted as e:
            if attempt == retries:
                raise DownloadError(
                    f"{url}: download interrupted ({e}); run again to resume from {part}"
                ) from None
            log.info("%s: %s; resuming", url, e)
    os.replace(part, dest)
    verify_file(dest, expected)
    return dest


# ----------------------------------------------------------------------------- archives


def safe_member(label: str, name: str) -> PurePosixPath:
    """The relative path of archive member ``name``; :class:`UnsafeArchiveError` if it is
    absolute or has a ``..`` part (backslashes count as separators).

    Not ``tarfile``'s ``filter="data"``: that one strips a leading ``/`` instead of refusing,
    lets a ``..`` that stays inside the destination and in-tree links through, and has no
    counterpart for zips; :func:`_members` streams both formats through this one check (and
    refuses every link) so that :func:`extract` can map, budget and de-duplicate members."""
    norm = name.replace("\\", "/")
    parts = PurePosixPath(norm).parts
    if norm.startswith("/") or re.match(r"^[A-Za-z]:", norm) or ".." in parts:
        raise UnsafeArchiveError(
            f"{label}: unsafe member {name!r} (absolute path or '..'); refusing to unpack"
        )
    return PurePosixPath(*[p for p in parts if p not in ("", ".")])


def _fmt_bytes(n: float) -> str:
    """``1234567`` -> ``'1.2 MB'`` (decimal units, as ``--max-unpacked-gb``)."""
    for unit, size in (("GB", 10**9), ("MB", 10**6), ("kB", 10**3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


@dataclass
class UnpackBudget:
    """How many bytes one downloaded archive may unpack to: at most ``max_bytes`` in all, and
    at most :data:`MAX_RATIO` times ``packed`` (the downloaded file's size) once past
    :data:`RATIO_FLOOR`. Nested archives share their outer archive's budget. ``written`` counts
    the bytes written so far."""

    label: str
    packed: int
    max_bytes: int
    written: int = 0

    @classmethod
    def of(cls, archive: Path, max_bytes: int) -> UnpackBudget:
        """A fresh budget for the downloaded file ``archive``."""
        return cls(archive.name, archive.stat().st_size, max_bytes)

    def check(self, label: str, total: int, verb: str) -> None:
        """:class:`UnpackLimitError` naming ``label`` when ``total`` bytes (``verb``: what the
        archive does with them) break the limit or the ratio."""
        if total > self.max_bytes:
            raise UnpackLimitError(
                f"{label}: {verb} more than {_fmt_bytes(self.max_bytes)} unpacked (the"
                f" --max-unpacked-gb limit, {self.max_bytes / GB:g}); refusing, nothing unpacked"
            )
        if total > RATIO_FLOOR and total > MAX_RATIO * max(self.packed, 1):
            source = "" if label == self.label else f" (the downloaded {self.label})"
            raise UnpackLimitError(
                f"{label}: {verb} {_fmt_bytes(total)} unpacked from {_fmt_bytes(self.packed)}"
                f"{source}, over {MAX_RATIO} times its size: a zip bomb?; refusing, nothing"
                " unpacked"
            )

    def add(self, label: str, n: int) -> None:
        """Count ``n`` more bytes written (raises as :meth:`check`)."""
        self.written += n
        self.check(label, self.written, "writes")


def _members(archive: Path, label: str):
    """Yield ``(relative path, is_dir, declared size, open())`` for the members of a zip or tar
    archive in archive order, each name and type checked before it is used (the caller unpacks
    into a staging folder that is thrown away on any error)."""
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as zf:
            for info in zf.infolist():
                rel = safe_member(label, info.filename)
                if (info.external_attr >> 16) & 0o170000 == 0o120000:
                    raise UnsafeArchiveError(f"{label}: unsafe member {info.filename!r} (a link)")
                yield rel, info.is_dir(), info.file_size, (lambda info=info: zf.open(info))
        return
    with tarfile.open(archive) as tf:
        for m in tf:  # streaming: one pass over a .tgz
            rel = safe_member(label, m.name)
            if not (m.isfile() or m.isdir()):
                raise UnsafeArchiveError(f"{label}: unsafe member {m.name!r} (link or device)")
            yield rel, m.isdir(), m.size, (lambda m=m: tf.extractfile(m))


def _declared_size(archive: Path, label: str, select) -> int:
    """The uncompressed bytes a zip's central directory declares for the members ``select``
    keeps (0 for a tar: a stream declares its sizes one member at a time)."""
    if not zipfile.is_zipfile(archive):
        return 0
    total = 0
    for rel, is_dir, size, _ in _members(archive, label):
        target = select(rel) if select is not None else rel
        if not is_dir and target is not None and target != PurePosixPath():
            total += size
    return total


def _copy_counted(src, dst, budget: UnpackBudget, label: str) -> None:
    """Copy a member's stream to ``dst`` in chunks, counting each against ``budget``."""
    while chunk := src.read(CHUNK):
        budget.add(label, len(chunk))
        dst.write(chunk)


def _write_member(
    out: Path, is_dir: bool, opener, budget: UnpackBudget, label: str, member: str
) -> bool:
    """Create folder ``out`` or write file ``out`` from ``opener()`` (never replacing a file);
    returns whether a file was written. :class:`DuplicateMemberError` naming ``label`` and
    ``member`` when the path is already taken."""
    try:
        if is_dir:
            out.mkdir(parents=True, exist_ok=True)
            return False
        out.parent.mkdir(parents=True, exist_ok=True)
        with opener() as src, open(out, "xb") as dst:
            _copy_counted(src, dst, budget, label)
        return True
    except (FileExistsError, NotADirectoryError):
        raise DuplicateMemberError(
            f"{label}: duplicate member {member!r} (another member already wrote that path, or"
            " a file where another has a folder); refusing to unpack"
        ) from None


def extract(
    archive: Path,
    dest: Path,
    select: Callable[[PurePosixPath], PurePosixPath | None] | None = None,
    label: str | None = None,
    blame: Path | None = None,
    budget: UnpackBudget | None = None,
) -> int:
    """Unpack a zip / tar(.gz) into ``dest`` safely; ``select`` maps a member's relative path to
    where it goes under ``dest`` (``None`` skips it). Returns the number of files written.

    ``label`` names the archive in errors; ``blame`` is the downloaded file a read error is
    blamed on (:class:`CorruptArchiveError`; defaults to ``archive``); ``budget`` limits the
    bytes written (:class:`UnpackBudget`; default: this archive's, with
    :data:`DEFAULT_MAX_UNPACKED_GB`). A zip's declared sizes are checked before anything is
    written. Raises :class:`UnsafeArchiveError`, :class:`DuplicateMemberError`,
    :class:`UnpackLimitError` or :class:`CorruptArchiveError`, each naming ``label``."""
    label = label or archive.name
    budget = budget or UnpackBudget.of(archive, int(DEFAULT_MAX_UNPACKED_GB * GB))
    written = 0
    try:
        declared = _declared_size(archive, label, select)
        budget.check(label, budget.written + declared, "declares")
        for rel, is_dir, size, opener in _members(archive, label):
            target = select(rel) if select is not None else rel
            if target is None or target == PurePosixPath():
                continue
            if not is_dir:
                budget.check(label, budget.written + size, "declares")
            out = Path(dest, target)
            written += _write_member(out, is_dir, opener, budget, label, rel.as_posix())
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, zlib.error) as e:
        with open(archive, "rb") as f:
            html = looks_like_html(f.read(2048))
        detail = " ".join(str(e).split())  # tarfile's ReadError spans lines
        why = "an HTML page, not an archive" if html else f"corrupt archive ({detail})"
        raise CorruptArchiveError(blame or archive, f"{label}: {why}") from None
    return written


def _require(path: Path, archive: str, what: str) -> None:
    if not path.exists():
        raise DownloadError(f"{archive}: not the expected layout, {what} is missing")


def _unpack_seven_scenes(
    scene: str, archives: dict[str, Path], staging: Path, max_bytes: int
) -> list[str]:
    """``<scene>.zip`` -> ``staging/<scene>/{seq-XX/, TrainSplit.txt, TestSplit.txt}``, the
    nested ``seq-XX.zip`` files unpacked in place and removed (all within one budget of
    ``max_bytes``)."""
    (archive,) = archives.values()
    budget = UnpackBudget.of(archive, max_bytes)
    extract(archive, staging, budget=budget)
    scene_dir = staging / scene
    _require(scene_dir, archive.name, f"top folder {scene}/")
    for inner in sorted(scene_dir.glob("seq-*.zip")):
        label = f"{archive.name}:{scene}/{inner.name}"
        extract(inner, scene_dir, label=label, blame=archive, budget=budget)
        inner.unlink()
    for split in ("TrainSplit.txt", "TestSplit.txt"):
        _require(scene_dir / split, archive.name, f"{scene}/{split}")
    if not any(p.is_dir() for p in scene_dir.glob("seq-*")):
        raise DownloadError(f"{archive.name}: not the expected layout, no {scene}/seq-XX folder")
    return [scene]


def _unpack_tum(
    sequence: str, archives: dict[str, Path], staging: Path, max_bytes: int
) -> list[str]:
    """``<sequence>.tgz`` -> ``staging/<sequence>/{rgb.txt, depth.txt, groundtruth.txt, ...}``
    (at most ``max_bytes``)."""
    (archive,) = archives.values()
    extract(archive, staging, budget=UnpackBudget.of(archive, max_bytes))
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        _require(staging / sequence / name, archive.name, f"{sequence}/{name}")
    return [sequence]


def _strip_top(rel: PurePosixPath, known: str) -> tuple[str, ...]:
    """Member parts without an extra top folder (``rgbd-scenes-v2/imgs/...`` -> ``imgs/...``)."""
    parts = rel.parts
    if len(parts) > 1 and parts[0] != known and parts[1] == known:
        return parts[1:]
    return parts


def _unpack_rgbd_v2(
    scene: str, archives: dict[str, Path], staging: Path, max_bytes: int
) -> list[str]:
    """The members of one scene_XX from the two whole-dataset zips -> ``staging/pc/XX.*`` and
    ``staging/imgs/scene_XX/`` (the extra top folder stripped; at most ``max_bytes`` from each
    zip)."""
    imgs_zip, pc_zip = (archives[name] for name in RGBD_V2_ARCHIVES)
    num = scene.split("_")[1]

    def select_imgs(rel: PurePosixPath) -> PurePosixPath | None:
        parts = _strip_top(rel, "imgs")
        return PurePosixPath(*parts) if parts[:2] == ("imgs", scene) else None

    def select_pc(rel: PurePosixPath) -> PurePosixPath | None:
        parts = _strip_top(rel, "pc")
        ok = len(parts) == 2 and parts[0] == "pc" and parts[1].startswith(f"{num}.")
        return PurePosixPath(*parts) if ok else None

    extract(imgs_zip, staging, select_imgs, budget=UnpackBudget.of(imgs_zip, max_bytes))
    extract(pc_zip, staging, select_pc, budget=UnpackBudget.of(pc_zip, max_bytes))
    _require(staging / "imgs" / scene, imgs_zip.name, f"imgs/{scene}/")
    _require(staging / "pc" / f"{num}.pose", pc_zip.name, f"pc/{num}.pose")
    pc_files = sorted(f"pc/{p.name}" for p in (staging / "pc").iterdir())
    return [*pc_files, f"imgs/{scene}"]  # the scene folder last: it makes the scene visible


def _unpack_nothing(
    scene: str, archives: dict[str, Path], staging: Path, max_bytes: int
) -> list[str]:
    raise ManualDownloadError("ScanNet is not downloadable here; see scannet_instructions()")


DATASETS: dict[str, DatasetInfo] = {
    "seven_scenes": DatasetInfo(
        "seven_scenes",
        "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8",
        SEVEN_SCENES,
        _seven_scenes_archives,
        _unpack_seven_scenes,
        "Microsoft Research licence agreement, non-commercial research use",
    ),
    "tum": DatasetInfo(
        "tum",
        "https://cvg.cit.tum.de/rgbd/dataset",
        TUM_DEFAULT,
        _tum_archives,
        _unpack_tum,
        "CC BY 4.0",
    ),
    "rgbd_v2": DatasetInfo(
        "rgbd_v2",
        "https://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2",
        RGBD_V2_SCENES,
        _rgbd_v2_archives,
        _unpack_rgbd_v2,
        "no licence stated; cite Lai, Bo, Fox, ICRA 2014",
    ),
    "scannet": DatasetInfo(
        "scannet",
        "http://kaldir.vc.in.tum.de/scannet",
        (),
        _no_archives,
        _unpack_nothing,
        "ScanNet Terms of Use (signed agreement required)",
    ),
}


def scannet_instructions(root: str | Path) -> str:
    """The steps to obtain ScanNet under its terms and export it for our reader."""
    root = Path(root)
    return f"""\
ScanNet is not downloaded automatically: it is released only to users who accept its Terms of Use.
  1. Fill in and sign the ScanNet Terms of Use agreement
     (http://kaldir.vc.in.tum.de/scannet/ScanNet_TOS.pdf) with your institutional e-mail address
     and send it to scannet@googlegroups.com (https://github.com/ScanNet/ScanNet#scannet-data).
  2. The maintainers reply with the official download script; fetch the .sens of each scan, e.g.
       python download-scannet.py -o SCANNET_DIR --id scene0000_00 --type .sens
  3. Export each scan with ScanNet's SensReader (SensReader/python/reader.py in
     https://github.com/ScanNet/ScanNet; on current NumPy replace np.fromstring by np.frombuffer):
       python reader.py --filename SCANNET_DIR/scans/scene0000_00/scene0000_00.sens \\
         --output_path {root}/scene0000_00 --export_color_images --export_depth_images \\
         --export_poses --export_intrinsics
  4. That gives {root}/sceneXXXX_XX/{{color/<i>.jpg, depth/<i>.png, pose/<i>.txt,
     intrinsic/intrinsic_depth.txt}}, the layout oca_bench.data.formats.scannet reads.
Nothing was downloaded."""


# ----------------------------------------------------------------------------- scenes


def dataset_info(name: str) -> DatasetInfo:
    """The table entry of ``name``; :class:`UsageError` naming the valid datasets otherwise."""
    if name not in DATASETS:
        raise UsageError(f"unknown dataset {name!r}; choose from {', '.join(DATASETS)}")
    return DATASETS[name]


def check_scenes(name: str, scenes: Sequence[str] | None) -> list[str]:
    """The scenes to fetch (the dataset's default list when ``scenes`` is empty), duplicates
    dropped; :class:`UsageError` naming a bad scene and the valid choices."""
    info = dataset_info(name)
    if not scenes:
        return list(info.scenes)
    out: list[str] = []
    for scene in scenes:
        valid = TUM_SEQUENCE_RE.match(scene) if name == "tum" else scene in info.scenes
        if not valid:
            if name == "tum":
                choices = "rgbd_dataset_freiburg[123]_<name>, e.g. " + ", ".join(info.scenes)
            else:
                choices = ", ".join(info.scenes) or "none (see the printed instructions)"
            raise UsageError(f"unknown {name} scene {scene!r}; choose from {choices}")
        if scene not in out:
            out.append(scene)
    return out


def archive_url(name: str, relpath: str, base_url: str | None = None) -> str:
    """Where archive ``relpath`` of dataset ``name`` lives: the official prefix, or
    ``base_url`` (a mirror / local test server) in its place."""
    base = (base_url or dataset_info(name).base_url).rstrip("/")
    return f"{base}/{relpath}"


# ----------------------------------------------------------------------------- unpacking


def _marker(downloads: Path, name: str, scene: str) -> Path:
    return downloads / f"{name}-{scene}.done"


def _already_unpacked(marker: Path, root: Path) -> list[str] | None:
    """The committed paths a marker lists, when the marker and all those paths exist."""
    if not marker.is_file():
        return None
    rels = [line for line in marker.read_text().splitlines() if line.strip()]
    if rels and all((root / rel).exists() for rel in rels):
        return rels
    return None


def _move_new(src: Path, dst: Path) -> bool:
    """Move ``src`` to ``dst`` only if ``dst`` does not exist (a file by ``link`` + ``unlink``,
    which cannot replace anything; a folder by ``rename``, which fails on a non-empty one);
    returns whether it moved."""
    try:
        if src.is_dir():
            os.rename(src, dst)
        else:
            try:
                os.link(src, dst)
            except FileExistsError:
                return False
            except OSError:  # no hard links on this file system
                if dst.exists() or dst.is_symlink():
                    return False
                os.rename(src, dst)
                return True
            src.unlink()
        return True
    except OSError as e:
        if e.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            return False
        raise


def _copy_new(src: Path, dst: Path) -> bool:
    """Copy file ``src`` to ``dst`` on another file system: into a temporary sibling first, then
    moved in only if ``dst`` is still absent; returns whether it was."""
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".download")
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        return _move_new(Path(tmp), dst)
    finally:
        Path(tmp).unlink(missing_ok=True)


def _merge(src: Path, dst: Path, rel: str, kept: list[str]) -> None:
    """Bring ``src`` (staged) to ``dst`` without deleting or replacing anything: move it in when
    ``dst`` is absent (copy it across file systems, e.g. into a symlinked scene folder), merge
    folder into folder, leave a file of the same content, and add ``rel`` to ``kept`` where
    ``dst`` holds something else."""
    if not (dst.exists() or dst.is_symlink()):
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            if _move_new(src, dst):
                return
        except OSError as e:
            if e.errno != errno.EXDEV:
                raise
            if src.is_file() and _copy_new(src, dst):
                return
            if src.is_dir():
                dst.mkdir(exist_ok=True)
    if src.is_dir() and dst.is_dir():
        for child in sorted(src.iterdir()):
            _merge(child, dst / child.name, f"{rel}/{child.name}", kept)
    elif not (src.is_file() and dst.is_file() and filecmp.cmp(src, dst, shallow=False)):
        kept.append(rel)


def commit(staging: Path, root: Path, rels: Iterable[str]) -> list[str]:
    """Move ``staging/<rel>`` into ``root/<rel>`` in order (renames on one file system) without
    deleting or overwriting anything already under ``root`` (:func:`_merge`). Returns the paths
    (relative to ``root``) left as they were because they differ from the archive's."""
    kept: list[str] = []
    for rel in rels:
        try:
            _merge(staging / rel, root / rel, rel, kept)
        except OSError as e:
            raise DownloadError(
                f"{root / rel}: cannot move the unpacked files in ({e.strerror or e})"
            ) from None
    return kept


def unpack_scene(
    name: str,
    scene: str,
    archives: dict[str, Path],
    root: Path,
    max_bytes: int = int(DEFAULT_MAX_UNPACKED_GB * GB),
) -> tuple[list[str], list[str]]:
    """Unpack one scene into a staging folder under ``<root>/.downloads`` (at most ``max_bytes``
    per archive) and commit it into ``root``; returns the committed paths (relative to root, the
    scene's folder last) and the paths kept as they were (:func:`commit`). A corrupt archive is
    moved aside so that the next run fetches it again; on any error nothing is moved in."""
    downloads = root / DOWNLOADS
    for stale in downloads.glob(f"unpack-{name}-{scene}-*"):
        shutil.rmtree(stale, ignore_errors=True)  # left by a killed run
    staging = Path(tempfile.mkdtemp(prefix=f"unpack-{name}-{scene}-", dir=downloads))
    try:
        try:
            rels = dataset_info(name).unpack(scene, archives, staging, max_bytes)
        except CorruptArchiveError as e:
            bad = rename_bad(e.path) if e.path.is_file() else e.path
            raise DownloadError(
                f"{e} (moved aside to {bad}; run again to download it again)"
            ) from None
        return rels, commit(staging, root, rels)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _warn_kept(name: str, scene: str, kept: list[str]) -> None:
    """One warning line counting and naming the files kept as the user's."""
    shown = ", ".join(kept[:3]) + (f" and {len(kept) - 3} more" if len(kept) > 3 else "")
    log.warning(
        "%s %s: kept %d of your path(s) that differ from the archive's (%s) as they are;"
        " move them away and run again to get the archive's versions",
        name,
        scene,
        len(kept),
        shown,
    )


def download_dataset(
    name: str,
    root: str | Path,
    scenes: Sequence[str] | None = None,
    base_url: str | None = None,
    checksums: dict[str, str | None] | None = None,
    keep_archives: bool = False,
    retries: int = 2,
    max_unpacked_gb: float = DEFAULT_MAX_UNPACKED_GB,
) -> list[Path]:
    """Download and unpack ``scenes`` of dataset ``name`` under ``root`` (see module doc).

    ``scenes``: names as in :data:`DATASETS` (default: the dataset's list); ``base_url``
    replaces the official host prefix; ``checksums``: archive file name -> ``"sha256:<hex>"`` /
    ``"md5:<hex>"``, on top of :data:`CHECKSUMS`; ``keep_archives`` keeps the downloaded
    archives; ``retries``: resumes of a dropped connection per archive; ``max_unpacked_gb``:
    the most one archive may unpack to (:class:`UnpackBudget`). Returns each scene's
    folder (``<root>/<scene>``, ``<root>/<sequence>``, ``<root>/imgs/scene_XX``). Raises
    :class:`UsageError` for unknown names, :class:`ManualDownloadError` for ScanNet and
    :class:`DownloadError` for anything that fails on the way.
    """
    info = dataset_info(name)
    if name == "scannet":
        raise ManualDownloadError(scannet_instructions(root))
    scenes = check_scenes(name, scenes)
    if not 0 < max_unpacked_gb < float("inf"):
        raise UsageError(f"max_unpacked_gb={max_unpacked_gb}: expected a number of GB > 0")
    root = Path(root)
    downloads = root / DOWNLOADS
    downloads.mkdir(parents=True, exist_ok=True)
    expected = {**CHECKSUMS, **(checksums or {})}
    still_needed = Counter(rel for scene in scenes for rel in info.archives(scene))
    fetched: dict[str, Path] = {}
    out = []
    for scene in scenes:
        marker = _marker(downloads, name, scene)
        rels = _already_unpacked(marker, root)
        if rels is not None:
            log.info("skip %s %s (already unpacked)", name, scene)
        else:
            for rel in info.archives(scene):
                if rel not in fetched:
                    fname = PurePosixPath(rel).name
                    url = archive_url(name, rel, base_url)
                    fetched[rel] = download_file(
                        url, downloads / fname, expected.get(fname), retries
                    )
            archives = {PurePosixPath(rel).name: fetched[rel] for rel in info.archives(scene)}
            log.info("unpack %s %s", name, scene)
            rels, kept = unpack_scene(name, scene, archives, root, int(max_unpacked_gb * GB))
            if kept:
                _warn_kept(name, scene, kept)
            # the kept paths are listed too: one moved away makes the next run install it
            atomic_write_text(marker, "".join(f"{rel}\n" for rel in [*kept, *rels]))
        out.append(root / rels[-1])
        for rel in info.archives(scene):
            still_needed[rel] -= 1
            if still_needed[rel] == 0 and not keep_archives:
                (downloads / PurePosixPath(rel).name).unlink(missing_ok=True)
    return out


# ----------------------------------------------------------------------------- CLI


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (no usage block), exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive_gb(text: str) -> float:
    """``--max-unpacked-gb`` value: a number > 0 (a one-line usage error otherwise)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of GB > 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Download the public raw datasets into the layouts oca_bench reads.",
    )
    p.add_argument("dataset", choices=list(DATASETS), help="which dataset")
    p.add_argument(
        "--scenes",
        nargs="+",
        metavar="SCENE",
        help="7-Scenes scenes, TUM sequences or RGB-D v2 scene_XX (default: the standard list)",
    )
    p.add_argument("--root", required=True, type=Path, help="dataset root to fill")
    p.add_argument("--base-url", help="mirror replacing the official host prefix")
    p.add_argument("--keep-archives", action="store_true", help="keep the downloaded archives")
    p.add_argument(
        "--max-unpacked-gb",
        type=_positive_gb,
        default=DEFAULT_MAX_UNPACKED_GB,
        metavar="GB",
        help="refuse an archive that unpacks to more than this (default %(default)g)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI edge: 0 done, 1 download / unpack failed (one line on stderr), 2 usage error, 130
    interrupted (Ctrl-C; a ``.part`` is resumed by the next run)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    if args.dataset == "scannet":
        print(scannet_instructions(args.root))
        return 0
    try:
        scenes = check_scenes(args.dataset, args.scenes)
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    log.addHandler(handler)
    previous_level = log.level
    log.setLevel(logging.INFO)
    try:
        paths = download_dataset(
            args.dataset,
            args.root,
            scenes,
            base_url=args.base_url,
            keep_archives=args.keep_archives,
            max_unpacked_gb=args.max_unpacked_gb,
        )
    except DownloadError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # the root not writable, the disk full, ...
        print(f"{PROG}: error: {e.filename or args.root}: {e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; run again to resume", file=sys.stderr)
        return 130
    finally:
        log.removeHandler(handler)
        log.setLevel(previous_level)
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
