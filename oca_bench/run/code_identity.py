"""The identity of the code that computes a number: a digest of source files and library versions.

A stage key and an evaluation key hold :func:`code_identity` (``{"train": ..., "eval": ...}``),
so that a change to the code that trains (models, losses, the data pipeline, the training loop)
retrains, and a change to the code that evaluates (matching, PnP, metrics, the test loop)
re-evaluates, instead of reusing the numbers the old code made.

- ``train``: SHA-256 (16 hex digits) over the relative path and bytes of every ``.py`` / ``.cpp``
  file of the package except :data:`REPORTING` (files that only read, report, validate or track:
  they change no stage's weights and no evaluation's records) and :data:`EVAL_ONLY`, plus the
  versions of the libraries that compute (:data:`LIBRARIES`, Python's minor version) and which
  form of the point backbone's neighbour operations runs (``point_ops``: the compiled kernels or
  their torch formulations, equal up to float rounding: oca_bench/models/point_ops.py);
- ``eval``: the same over the training files and :data:`EVAL_ONLY` (an evaluation depends on both).

Config files are not hashed: their values reach the keys as settings. A new module is hashed by
default (it is in neither list). :func:`code_identity` is computed once per process; pass
``root`` to hash another tree (tests).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import platform
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent  # the oca_bench package
SOURCE_SUFFIXES = (".py", ".cpp")
# files (relative to the package root, "/" separated; a trailing "/" is a folder) that cannot
# change a stage's weights or an evaluation's per-pair records
REPORTING = (
    "__main__.py",
    "bench/",
    "config/__init__.py",
    "config/compose.py",
    "config/options.py",
    "config/preflight.py",
    "config/schema.py",
    "data/download.py",
    "report/",
    "run/code_identity.py",
    "run/eval_cache.py",
    "run/run_info.py",
    "run/sweep.py",
    "stages.py",
    "tables.py",
    "tracking/",
    "util/atomic.py",
    "util/interrupts.py",
    "viz/",
)
# files that act only at test time: they enter evaluation keys, not stage keys
EVAL_ONLY = ("metrics.py", "models/lit_eval.py", "run/batch_cache.py", "run/evaluation.py")
LIBRARIES = ("torch", "numpy", "scipy", "lightning", "opencv-python-headless", "open3d")


def _matches(rel: str, patterns: tuple[str, ...]) -> bool:
    return any(rel == p or (p.endswith("/") and rel.startswith(p)) for p in patterns)


def source_files(root: Path = PACKAGE_ROOT) -> list[tuple[str, Path]]:
    """``(relative path, path)`` of every source file under ``root``, sorted; caches and
    hidden folders left out."""
    out = []
    for p in root.rglob("*"):
        rel = p.relative_to(root).as_posix()
        if p.suffix not in SOURCE_SUFFIXES or not p.is_file():
            continue
        if any(part.startswith(".") or part == "__pycache__" for part in rel.split("/")):
            continue
        out.append((rel, p))
    return sorted(out)


def point_ops_backend() -> str:
    """``"compiled"`` where the point backbone's kernels are built and not turned off
    (``OCA_BENCH_POINT_OPS=torch``), else ``"torch"``: what ``models.point_ops.compiled()`` says,
    by the same import of the extension (it loads no torch), so a built file that does not load
    counts as the torch form it falls back to."""
    import importlib
    import os

    if os.environ.get("OCA_BENCH_POINT_OPS", "") == "torch":
        return "torch"
    try:
        importlib.import_module("oca_bench.models._point_ops")
    except ImportError:
        return "torch"
    return "compiled"


def library_versions() -> dict[str, str]:
    """Versions of :data:`LIBRARIES` (``"absent"`` where one is not installed), Python's
    ``major.minor`` and the neighbour operations' form (``point_ops``)."""
    out = {"python": ".".join(platform.python_version_tuple()[:2])}
    out["point_ops"] = point_ops_backend()
    for name in LIBRARIES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def _digest(files: list[tuple[str, Path]], libraries: dict[str, str]) -> str:
    h = hashlib.sha256()
    for rel, path in files:
        data = path.read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    for name, version in sorted(libraries.items()):
        h.update(f"{name}={version}\0".encode())
    return h.hexdigest()[:16]


def digests(root: Path = PACKAGE_ROOT, libraries: dict[str, str] | None = None) -> dict[str, str]:
    """``{"train": digest, "eval": digest}`` of the source tree at ``root`` (see the module
    docstring)."""
    libs = library_versions() if libraries is None else libraries
    files = [(r, p) for r, p in source_files(root) if not _matches(r, REPORTING)]
    train = [(r, p) for r, p in files if not _matches(r, EVAL_ONLY)]
    return {"train": _digest(train, libs), "eval": _digest(files, libs)}


@functools.lru_cache(maxsize=1)
def code_identity() -> dict[str, str]:
    """This process's package: ``{"train": ..., "eval": ...}`` (computed once)."""
    return digests()


__all__ = ["EVAL_ONLY", "LIBRARIES", "REPORTING", "code_identity", "digests", "source_files"]
