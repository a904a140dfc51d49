"""Evaluations as cached units, like stages: one result per evaluation key.

``<root>/<eval_key>/result.json`` holds what an evaluation produced: ``metrics`` (name ->
float, as logged), ``params``, ``records`` (the per-pair records), ``identity`` (the eval
identity the key hashes), ``run_id`` and ``experiment`` of the MLflow run that logged it.
``<root>/<eval_key>.lock`` guards computing it, so two identical experiments started together
evaluate each cell once: the second waits, then reads the result back (metrics and records are
never recomputed). Results are written atomically; an unreadable one is moved to
``<root>/quarantine/`` (:func:`oca_bench.atomic.move_aside`) and recomputed.

Library code: keys and results arrive as plain values.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from filelock import FileLock

from oca_bench.atomic import atomic_write_text, move_aside

log = logging.getLogger(__name__)


class EvalCache:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.root / key / "result.json"

    def lock(self, key: str, timeout: float = -1) -> FileLock:
        return FileLock(str(self.root / f"{key}.lock"), timeout=timeout)

    def get(self, key: str) -> dict | None:
        """The stored result, or None (none yet, or an unreadable one, which is moved aside;
        call with the key's lock held)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            result = json.loads(path.read_text())
            if not isinstance(result, dict) or result.get("key") != key:
                raise ValueError("not a result of this key")
            return result
        except (OSError, ValueError) as e:
            dest = move_aside(path.parent, self.root / "quarantine", f"unreadable result: {e}")
            log.warning("evaluation %s: result unreadable (%s); moved to %s", key, e, dest)
            return None

    def put(self, key: str, result: dict) -> Path:
        return atomic_write_text(self.path(key), json.dumps({**result, "key": key}))
