"""Collated evaluation batches kept in memory across the evaluation passes of one process.

An experiment evaluates many cells on the same test pairs (``make run``: ~12 cells per
training seed, all on the one test split of the run's data seed, ~36 passes per worker
process). Reading a pair (image, depth, fragment) and collating it (the KPConv pyramid) costs
~20% of a scale=cpu evaluation pass and gives the same batch every time, so the first pass
keeps them and the later ones are served from memory.

``BatchCache(max_bytes)``; ``cache.dataset(key, base, collate) -> CachedBatches``: a map-style
dataset of ``len(base)`` collated batches (``collate([base[i]])``), each kept under ``key`` the
first time it is made while the cache holds less than ``max_bytes`` (the least recently used
keys are dropped first to make room; a batch that does not fit is made again each time).
``key`` must name everything that made the batches: :meth:`oca_bench.run.data_roles.DataRoles.
eval_loader` hashes the role's data identity, split protocol, split, pair cap, data seed, the
collate's settings and the data code's identity, so a changed setting never meets a stale
batch. Served batches are the very dicts stored: their consumers (Lightning's test loop, the
model, ``lit_eval``) read them and never write, except into the ``memo``
(:class:`~oca_bench.models.skeleton_nodes.PairMemo`) each kept batch carries, where the model
keeps the node partition and GT node pairs it derived from the pair (not from the weights:
~20 ms a scale=cpu pair; a few hundred KB, not counted in ``max_bytes``).
tests/test_batch_cache.py checks the records of cached passes against uncached ones.

Loaded in the DataLoader's worker processes (``num_workers`` > 0), batches are stored in the
worker's copy and lost with it: the cache then saves nothing and changes nothing.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

from oca_bench.models.skeleton_nodes import PairMemo

DEFAULT_MAX_BYTES = 3 << 29  # 1.5 GiB: scale=cpu's 240 test pairs (~3.3 MB each) fit


def batch_bytes(batch: dict) -> int:
    """Bytes of the tensors of a collated batch (lists of tensors included)."""
    import torch

    n = 0
    for v in batch.values():
        for t in v if isinstance(v, list | tuple) else [v]:
            if isinstance(t, torch.Tensor):
                n += t.numel() * t.element_size()
    return n


class BatchCache:
    """Collated batches by key, at most ``max_bytes`` of tensors (module doc)."""

    def __init__(self, max_bytes: int = DEFAULT_MAX_BYTES):
        if int(max_bytes) < 0:
            raise ValueError(f"BatchCache: max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._entries: OrderedDict[str, dict[int, dict]] = OrderedDict()
        self._sizes: dict[str, int] = {}
        self.made = 0  # batches collated (not served from memory), for tests and logs
        self.served = 0  # batches served from memory

    @property
    def nbytes(self) -> int:
        return sum(self._sizes.values())

    def keys(self) -> list[str]:
        return list(self._entries)

    def get(self, key: str, index: int) -> dict | None:
        entry = self._entries.get(key)
        if entry is None or index not in entry:
            return None
        self._entries.move_to_end(key)
        self.served += 1
        return entry[index]

    def put(self, key: str, index: int, batch: dict) -> bool:
        """Keep ``batch`` as item ``index`` of ``key`` if it fits (dropping other keys, least
        recently used first, to make room); returns whether it was kept."""
        size = batch_bytes(batch)
        for other in list(self._entries):
            if self.nbytes + size <= self.max_bytes:
                break
            if other != key:
                del self._entries[other]
                del self._sizes[other]
        if self.nbytes + size > self.max_bytes:
            return False
        self._entries.setdefault(key, {})[index] = batch
        self._entries.move_to_end(key)
        self._sizes[key] = self._sizes.get(key, 0) + size
        return True

    def dataset(self, key: str, base, collate: Callable[[list], dict]) -> CachedBatches:
        return CachedBatches(self, key, base, collate)


class CachedBatches:
    """A map-style dataset of ``len(base)`` collated batches, from ``cache`` under ``key``
    where kept there, else ``collate([base[i]])`` (then offered to the cache). Load it with
    ``batch_size=None`` and an identity ``collate_fn`` (:func:`identity`)."""

    def __init__(self, cache: BatchCache, key: str, base, collate: Callable[[list], dict]):
        self.cache, self.key, self.base, self.collate = cache, key, base, collate

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict:
        batch = self.cache.get(self.key, index)
        if batch is None:
            import torch

            # plain tensors even when made in a test loop's inference mode: a kept batch may
            # be served where that mode is off (trainer.inference_mode=false)
            with torch.inference_mode(False):
                batch = self.collate([self.base[index]])
            # where the model keeps what it derives from the pair alone (node partition, GT
            # node pairs) for the later passes over this batch
            batch["memo"] = PairMemo()
            self.cache.made += 1
            self.cache.put(self.key, index, batch)
        return batch


def identity(batch):
    """A DataLoader ``collate_fn`` for items that are batches already (``batch_size=None``)."""
    return batch


__all__ = ["DEFAULT_MAX_BYTES", "BatchCache", "CachedBatches", "batch_bytes", "identity"]
