"""Content keys: the canonical JSON of a value and SHA-256 digests of it or of a file."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

CHUNK = 1 << 20  # bytes read at a time when hashing a file


def canonical_json(obj: Any) -> str:
    """Sorted keys, no spaces; a value JSON cannot hold is written as its ``str``."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def json_sha256(obj: Any) -> str:
    """The full SHA-256 hex digest of :func:`canonical_json`."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def content_key(obj: Any, length: int = 16) -> str:
    """:func:`json_sha256` cut to ``length`` hex characters."""
    return json_sha256(obj)[:length]


def file_digest(path: str | Path, algo: str = "sha256") -> str:
    """Hex digest (any :func:`hashlib.new` algorithm) of a file, read in chunks."""
    h = hashlib.new(algo)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def file_sha256(path: str | Path) -> str:
    return file_digest(path, "sha256")
