"""Evaluations as cached units, like stages: one result per evaluation key.

``<root>/<eval_key>/result.json`` holds what an evaluation produced: ``metrics`` (name ->
float, as logged), ``params``, ``records`` (the per-pair records), ``identity`` (the eval
identity the key hashes), ``run_id`` and ``experiment`` of the MLflow run that logged it.
``<root>/<eval_key>.lock`` guards computing it, so two identical experiments started together
evaluate each cell once: the second waits, then reads the result back (metrics and records are
never recomputed). Results are written atomically; an unreadable one is moved to
``<root>/quarantine/`` (:func:`oca_bench.util.atomic.move_aside`) and recomputed. Beside each
result, ``identity.json`` holds its identity alone, so :meth:`EvalCache.find` can look results up by
part of their identity (``cache.code_identity=false``: the same evaluation under other code)
without reading every result's records.

Library code: keys and results arrive as plain values.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from filelock import FileLock

from oca_bench.util.atomic import atomic_write_text, move_aside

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
        path = atomic_write_text(self.path(key), json.dumps({**result, "key": key}))
        if "identity" in result:
            atomic_write_text(path.parent / "identity.json", json.dumps(result["identity"]))
        return path

    def find(self, ident: dict, ignore: tuple[str, ...]) -> str | None:
        """The key of a stored result whose identity equals ``ident`` but for the fields
        ``ignore`` (the newest such), or None."""

        def strip(d: dict) -> dict:
            return {k: v for k, v in d.items() if k not in ignore}

        want, found = strip(json.loads(json.dumps(ident))), []
        for side in self.root.glob("*/identity.json"):
            try:
                got = json.loads(side.read_text())
            except (OSError, ValueError):
                continue
            if (
                isinstance(got, dict)
                and strip(got) == want
                and self.path(side.parent.name).is_file()
            ):
                found.append((side.stat().st_mtime, side.parent.name))
        return max(found)[1] if found else None
