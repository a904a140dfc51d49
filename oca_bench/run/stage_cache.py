"""The checkpoint cache of training stages: one folder per stage key (``model.pt`` +
``meta.json``, written atomically with their SHA-256), file locks so that parallel jobs train a
stage once, quarantine of checkpoints that fail their checksum or do not load as plain tensors,
and the tags and card (``checkpoint/meta.json``) a train run carries about its checkpoint."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import torch
from filelock import FileLock

from oca_bench.tracking.tracker import TAG
from oca_bench.util.atomic import atomic_open, atomic_write_text, move_aside
from oca_bench.util.determinism import state_dict_sha256
from oca_bench.util.keys import file_sha256

log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """A stage checkpoint that cannot be trusted: unreadable, truncated, not a plain tensor
    dict, or not the file its meta's checksum names."""


class StageCache:
    """``<root>/<key>/model.pt`` + ``meta.json``; ``<root>/<key>.lock`` guards training.

    ``meta.json`` (written after the checkpoint) holds the checkpoint's SHA-256. A checkpoint
    is loaded with ``torch.load(weights_only=True)`` (tensors and plain containers only, no
    arbitrary pickle) after its checksum matched; one that fails either is a
    :class:`CheckpointError`, and :meth:`quarantine` moves its folder aside to
    ``<root>/quarantine/<key>-<time>/`` (kept for inspection, never deleted)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def dir(self, key: str) -> Path:
        return self.root / key

    def ckpt(self, key: str) -> Path:
        return self.dir(key) / "model.pt"

    def done(self, key: str) -> bool:
        return self.ckpt(key).is_file() and (self.dir(key) / "meta.json").is_file()

    def lock(self, key: str, timeout: float = -1) -> FileLock:
        return FileLock(str(self.root / f"{key}.lock"), timeout=timeout)

    def save(self, key: str, state_dict: dict, meta: dict) -> Path:
        d = self.dir(key)
        d.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"state_dict": packed(state_dict), "meta": meta}, self.ckpt(key))
        meta = {**meta, "sha256": file_sha256(self.ckpt(key))}
        atomic_write_text(d / "meta.json", json.dumps(meta, indent=2, default=str))
        return self.ckpt(key)

    def meta(self, key: str) -> dict:
        path = self.dir(key) / "meta.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise CheckpointError(f"stage meta {path} is unreadable: {e}") from e

    def verify(self, key: str) -> None:
        """Raise :class:`CheckpointError` unless the checkpoint matches its meta's checksum,
        loads as plain tensors and holds the weights its meta's ``weights_sha256`` names (a
        file planted together with a matching ``sha256`` in ``meta.json`` fails here too)."""
        meta = self.meta(key)
        self._check_file(key, meta.get("sha256"))
        obj = self.load(key)
        want = meta.get("weights_sha256")
        if want is not None and state_dict_sha256(obj["state_dict"]) != want:
            raise CheckpointError(
                f"stage checkpoint {self.ckpt(key)}: its weights are not the saved "
                f"{want[:12]} named in {self.dir(key) / 'meta.json'}"
            )

    def weights_sha256(self, key: str) -> str:
        """The SHA-256 of the checkpoint's weights (from its meta; computed for an older cache
        that did not record it)."""
        want = self.meta(key).get("weights_sha256")
        return want or state_dict_sha256(self.load(key)["state_dict"])

    def find_base(self, base_key: str) -> list[str]:
        """Keys of finished stages whose ``meta.json`` records ``base_key`` (the same stage
        under other code), newest first."""
        found = []
        for side in self.root.glob("*/meta.json"):
            try:
                meta = json.loads(side.read_text())
            except (OSError, ValueError):
                continue
            if meta.get("base_key") == base_key and self.done(side.parent.name):
                found.append((str(meta.get("finished", "")), side.parent.name))
        return [k for _, k in sorted(found, reverse=True)]

    def _check_file(self, key: str, want: str | None) -> None:
        if want is None:
            return
        try:
            got = file_sha256(self.ckpt(key))
        except OSError as e:
            raise CheckpointError(f"stage checkpoint {self.ckpt(key)} is unreadable: {e}") from e
        if got != want:
            raise CheckpointError(
                f"stage checkpoint {self.ckpt(key)}: SHA-256 {got[:12]} is not the saved "
                f"{want[:12]} (changed or truncated since it was written)"
            )

    def load(self, key: str) -> dict:
        path = self.ckpt(key)
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - name the file
            raise CheckpointError(f"stage checkpoint {path} is unreadable: {e}") from e
        if not isinstance(obj, dict) or not isinstance(obj.get("state_dict"), dict):
            raise CheckpointError(f"stage checkpoint {path} holds no state_dict")
        return obj

    def quarantine(self, key: str, reason: str) -> Path:
        """Move ``<root>/<key>/`` to ``<root>/quarantine/<key>-<time>-<pid>/`` with
        ``reason.txt``."""
        dest = move_aside(self.dir(key), self.root / "quarantine", reason)
        log.warning("stage %s: %s; moved to %s, retraining", key, reason, dest)
        return dest


def packed(state_dict: dict) -> dict:
    """``state_dict`` with its tensors as views of one contiguous buffer per (dtype, device), in
    the same order, names, shapes and values (``determinism.state_dict_sha256`` is unchanged);
    other values, and sparse or quantized tensors, as they are. ``torch.save`` writes one
    storage per buffer instead of one per tensor, and ``torch.load(weights_only=True)``, whose
    unpickler is Python, rebuilds a few storages instead of ~400: a scale=cpu stage loads ~2x
    faster. The file still loads as the plain dict of tensors (the views keep their shapes;
    strides are the contiguous ones)."""
    groups: dict[tuple, list[str]] = {}
    for name, t in state_dict.items():
        if isinstance(t, torch.Tensor) and t.layout == torch.strided and not t.is_quantized:
            groups.setdefault((t.dtype, t.device), []).append(name)
    out = dict(state_dict)
    for names in groups.values():
        tensors = [state_dict[n].detach() for n in names]
        buf = torch.cat([t.reshape(-1) for t in tensors])
        for name, t, view in zip(
            names, tensors, buf.split([t.numel() for t in tensors]), strict=True
        ):
            out[name] = view.view(t.shape)
    return out


def atomic_torch_save(obj: Any, path: Path) -> None:
    with atomic_open(path, "wb") as f:
        torch.save(obj, f)


CHECKPOINT_TAG = TAG + "checkpoint"  # a train run's checkpoint: absolute path of model.pt


CHECKPOINT_SHA_TAG = TAG + "checkpoint_sha256"  # ... and its file's SHA-256


WEIGHTS_SHA_TAG = TAG + "weights_sha256"  # ... and its weights' (determinism.state_dict_sha256)


THREADS_TAG = TAG + "torch_threads"  # the intra-op thread count it trained with


class StageFailed(RuntimeError):
    """A stage could not be trained (non-finite / exploding loss, ...); carries the reason."""

    def __init__(self, stage: str, reason: str):
        super().__init__(f"stage {stage} failed: {reason}")
        self.stage, self.reason = stage, reason


def checkpoint_card(path: Path, meta: dict, module_kwargs: dict) -> dict:
    """``checkpoint/meta.json`` of a train run: the cache's meta (key, config, SHA-256s, ...),
    the checkpoint's absolute path, the module's class and constructor arguments, and how to
    load it."""
    run = meta.get("run_id")
    return {
        **meta,
        "path": str(path),
        "module_class": "oca_bench.models.lit.I2PLitModule",
        "module_kwargs": module_kwargs,
        "load": [
            "from oca_bench.stages import load_stage_module",
            f"module = load_stage_module({run!r}, tracking_uri=URI)  # or the stage key "
            f"{meta.get('key')!r} with cache_root=<outputs>/cache/stages, or the path",
            "# by hand: module = I2PLitModule(**module_kwargs); "
            "module.load_state_dict(torch.load(path, weights_only=True)['state_dict'])",
        ],
    }
