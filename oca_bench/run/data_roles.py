"""The data roles of an experiment (``source`` and each target): configs, identities, loaders.

In (plain dicts): ``source`` and ``targets`` (name -> node), each a ``conf/data/*.yaml`` node
(``format``, ``dataset``, ``synthetic``, ``root``, ``split_protocol``, ``domain`` for synthetic
data, ``pairs``, ...); the ``scale`` node (its ``name``, ``data`` and ``model.loss`` sections); the
``protocol``; ``data_dir`` (where synthetic data is generated), ``cache_dir`` (pair index,
neighbour limits), the run's ``seed``, the loaders' ``num_workers``, ``processes`` (that may write
a synthetic role's scenes at once) and ``synthetic_cap``
(``{scenes, sequences_per_scene, frames}`` or None: a debug run's cap on the size of the
synthetic data it generates, ``debug.synthetic``).

Out (:class:`DataRoles`, every result computed once per run):

- ``config(role) -> dict``: the role's data config with its root decided (synthetic data:
  ``<data_dir>/<domain>-<format>-<scale>``, or with a ``synthetic_cap`` that makes it smaller
  its sizes capped and ``-<scenes>x<sequences>x<frames>`` appended: a debug run never
  generates, replaces or reads the scale's full-size data; a root given by the user is real
  data) and
  2D3D-MATR's ``pairs.overlap_threshold: auto`` replaced by its value for the role's dataset
  (:func:`oca_bench.data.formats.matr_pkl.overlap_threshold`);
- ``dataset(role) -> str``: WHICH dataset the role reads (its config's ``dataset``: the name
  its runs are tagged and its tables filtered with), whatever its ``format``;
- ``split_protocol(role)``: ``finetune`` for the targets of the fine-tuning protocol, else the
  config's ``split_protocol``, where ``auto`` (the data configs' default) is ``all`` for a real
  target of the zero-shot protocol (never trained on: every pair is tested) and ``official``
  for anything else (a source; a synthetic target, whose test split is a fixed set of pairs
  the default tables, keys and time budget rest on); :meth:`config` holds it resolved, so the
  keys made before ``auto`` existed stay as they were;
- ``check_pairs(need, min_key)``: builds (or loads) the pairs of each ``(role, split) ->
  minimum`` of ``need`` and raises a one-line :class:`UsageError` naming the role's data key,
  what it found and the fix where a split holds fewer pairs (:func:`oca_bench.data.build.
  describe_pairs`); the experiment calls it before it trains anything;
- ``identity(role) -> {data, scale_data, split, generator | fingerprint}``: what decides the
  role's data, by content (it enters stage and evaluation keys); ``data`` leaves ``dataset``
  out where it equals ``format`` (raw readers, synthetic data: implied by the format);
- ``fingerprint(role)``: ``{root, sha256, files, ...}`` of a real data root;
  ``sources() -> role -> {root, synthetic, domain} | fingerprint``, for the logs;
- ``datasets(role, split_protocol) -> split -> PairDataset`` (a synthetic role's data
  generated first where its root lacks it, timed apart from the pairs: ``generated``, role ->
  seconds, and a log line); ``skips``: ``"role:split" -> reason -> count`` of the frames the
  readers skipped;
- ``collate() -> PyramidCollate``: the point pyramid of ``scale.data`` with neighbour limits
  calibrated once on the source's training split (cached by the source's identity);
- ``loader(role, split_protocol, split, shuffle, limit, seed=None) -> DataLoader`` (batch
  size 1; ``limit`` evenly spaced pairs; ``seed`` orders the shuffle, default the run's);
  ``eval_loader(role, split_protocol, split, limit)``: the same pairs in order, their
  collated batches kept across this process's evaluation passes (``batch_cache``, at most
  ``batch_cache_bytes``, keyed by ``eval_batches_key``: :mod:`oca_bench.run.batch_cache`);
  ``stage_loaders(stage_cfg) -> (train loader, None)``: a stage's training data (its role,
  split and pair cap, shuffled by :func:`oca_bench.run.chain.stage_seed`).
"""

from __future__ import annotations

import copy
import json
import logging
import time
from pathlib import Path

from oca_bench.data.names import AUTO_SPLIT, DATASETS, implied_dataset
from oca_bench.run.batch_cache import DEFAULT_MAX_BYTES, BatchCache
from oca_bench.run.chain import stage_seed
from oca_bench.util.atomic import atomic_write_text
from oca_bench.util.determinism import seed_worker
from oca_bench.util.errors import UsageError
from oca_bench.util.keys import content_key

log = logging.getLogger(__name__)


SYNTHETIC_SIZES = ("scenes", "sequences_per_scene", "frames")  # what synthetic_cap caps


def role_key(role: str) -> str:
    """The config key of a data role: ``source`` or ``targets.<name>``."""
    return "source" if role == "source" else f"targets.{role}"


class DataRoles:
    """Configs, identities, datasets and loaders of the source and the targets (see the
    module docstring); a bad data setting is a :class:`UsageError` naming its key."""

    def __init__(
        self,
        source: dict,
        targets: dict[str, dict],
        scale: dict,
        *,
        protocol: str,
        data_dir: str | Path,
        cache_dir: str | Path,
        seed: int,
        num_workers: int,
        processes: int = 1,
        synthetic_cap: dict | None = None,
        batch_cache_bytes: int = DEFAULT_MAX_BYTES,
    ):
        from oca_bench.data.build import check_data_settings

        self.source, self.targets, self.scale = source, targets, scale
        self.synthetic_cap = {k: int(v) for k, v in (synthetic_cap or {}).items() if v}
        bad = sorted(set(self.synthetic_cap) - set(SYNTHETIC_SIZES))
        if bad:
            raise UsageError(
                f"debug.synthetic: unknown key(s) {', '.join(bad)} (known: "
                f"{', '.join(SYNTHETIC_SIZES)})"
            )
        self.protocol, self.seed, self.num_workers = protocol, int(seed), int(num_workers)
        self.processes = max(1, int(processes))  # processes that may generate synthetic scenes
        self.data_dir, self.cache_dir = Path(data_dir), Path(cache_dir)
        self.roles = ["source", *sorted(targets)]  # the data roles it reads
        for role in self.roles:
            try:
                check_data_settings(self._node(role), scale["data"], role_key(role))
            except ValueError as e:
                raise UsageError(str(e)) from None
        if self._node("source").get("split_protocol") == "all":
            raise UsageError(
                "source.split_protocol=all: every pair in test leaves the source nothing to "
                "train on; use official or temporal (all is for a target never trained on)"
            )
        self._datasets: dict[str, dict] = {}
        self._fingerprints: dict[str, dict] = {}
        self._neighbor_limits: list[int] | None = None
        self.skips: dict[str, dict] = {}
        self.generated: dict[str, float] = {}  # role -> seconds its synthetic data took
        self.batch_cache = BatchCache(batch_cache_bytes)  # evaluation batches (eval_loader)

    def _node(self, role: str) -> dict:
        return self.source if role == "source" else self.targets[role]

    def config(self, role: str) -> dict:
        cfg = copy.deepcopy(self._node(role))
        if cfg["synthetic"]:
            if cfg["root"]:
                cfg["synthetic"] = False  # a root given by the user is real data: never generate
            else:
                name = f"{cfg['domain']}-{cfg['format']}-{self.scale['name']}"
                capped = {k: min(int(cfg[k]), n) for k, n in self.synthetic_cap.items() if k in cfg}
                if any(capped[k] != int(cfg[k]) for k in capped):  # smaller: a folder of its own
                    cfg.update(capped)
                    name += "-" + "x".join(str(int(cfg[k])) for k in SYNTHETIC_SIZES)
                cfg["root"] = str(self.data_dir / name)
        if cfg.get("split_protocol") == AUTO_SPLIT:
            cfg["split_protocol"] = self._auto_split(role, cfg["synthetic"])
        pairs = cfg.get("pairs") or {}
        if cfg["format"] == "matr_pkl" and "overlap_threshold" in pairs:
            from oca_bench.data.formats.matr_pkl import overlap_threshold

            value = overlap_threshold(pairs["overlap_threshold"], self.dataset(role))
            cfg["pairs"] = {**pairs, "overlap_threshold": value}
        return cfg

    def dataset(self, role: str) -> str:
        """Which dataset the role reads (``seven_scenes`` for 2D3D-MATR's 7-Scenes pickles)."""
        node = self._node(role)
        if node.get("dataset") is None:
            raise UsageError(f"{role_key(role)}.dataset: missing (one of {', '.join(DATASETS)})")
        return str(node["dataset"])

    def _auto_split(self, role: str, synthetic: bool) -> str:
        """What ``split_protocol: auto`` stands for: ``all`` for a real target of a zero-shot
        experiment (it is never trained on), else ``official`` (a source; a synthetic target
        keeps its fixed test split; a fine-tuning target's split is ``finetune`` whatever its
        config says, :meth:`split_protocol`)."""
        zero_shot_target = self.protocol == "zero_shot" and role != "source"
        return "all" if zero_shot_target and not synthetic else "official"

    def split_protocol(self, role: str) -> str:
        if self.protocol == "fine_tuning" and role != "source":
            return "finetune"
        return self.config(role)["split_protocol"]

    def identity(self, role: str) -> dict:
        """What decides a role's data, by content: the reader settings (the data config less
        its root), the scale's data section, the split, and for real data the root's content
        fingerprint (:mod:`oca_bench.data.fingerprint`), for synthetic data the generator's
        identity. The root's path never enters: a moved dataset or outputs folder keeps its
        keys, a dataset fixed in place gets new ones. The dataset's name enters only where its
        format does not imply it (2D3D-MATR's pickles), so raw and synthetic keys stay as
        they were before ``dataset`` was a key; likewise ``neighbor_limits`` enters only where
        set (null: calibrated from that very data, as before the key existed)."""
        data = self.config(role)
        implied = ("root", "dataset") if implied_dataset(data) else ("root",)
        reader = {k: v for k, v in data.items() if k not in implied}
        split = self.split_protocol(role)
        scale_data = dict(self.scale["data"])
        if scale_data.get("neighbor_limits", 0) is None:
            del scale_data["neighbor_limits"]
        ident = {"data": reader, "scale_data": scale_data, "split": split}
        if data["synthetic"]:
            from oca_bench.data.synthetic.generator import generator_identity

            ident["generator"] = generator_identity(data["domain"])
        else:
            ident["fingerprint"] = self.fingerprint(role)["sha256"]
        return ident

    def fingerprint(self, role: str) -> dict:
        """The content fingerprint of a real data root (computed once per run)."""
        if role not in self._fingerprints:
            from oca_bench.data.fingerprint import fingerprint

            root = self.config(role)["root"]
            key = role_key(role)
            if not root or str(root) == "???":
                raise UsageError(f"{key}.root: no data root given (e.g. {key}.root=/data/7scenes)")
            try:
                # large files' content hashes are cached beside the pair indexes
                fp = fingerprint(root, self.cache_dir / "pairs")
                self._fingerprints[role] = {"root": str(root), **fp}
            except FileNotFoundError as e:
                raise UsageError(f"{key}.root: {e}") from None
        return self._fingerprints[role]

    def sources(self) -> dict:
        """Root and fingerprint (real data) or generator identity (synthetic) of every role
        this experiment reads, for the logs."""
        out = {}
        for role in self.roles:
            data = self.config(role)
            if data["synthetic"]:
                out[role] = {"root": data["root"], "synthetic": True, "domain": data["domain"]}
            else:
                out[role] = self.fingerprint(role)
        return out

    def datasets(self, role: str, split_protocol: str) -> dict:
        key = f"{role}:{split_protocol}"
        if key not in self._datasets:
            from oca_bench.data.build import build_source_datasets
            from oca_bench.models.losses import MatrLoss

            fine_patches = self.scale["model"]["loss"].get("fine_patches")  # None: MATR's loss
            self.generate(role)  # timed apart from the pairs
            ds = build_source_datasets(
                self.config(role),
                self.scale["data"],
                cache_dir=self.cache_dir / "pairs",
                split_protocol=split_protocol,
                seed=self.seed,
                gt_correspondences=MatrLoss.uses_gt_correspondences(fine_patches),
                name=role_key(role),
            )
            self._datasets[key] = ds
            skips = getattr(ds["train"], "skips", None)
            if skips is not None:
                self.skips[key] = dict(getattr(skips, "counts", {}))
            sizes = {s: len(d) for s, d in ds.items()}
            log.info("data %s (%s): %s", role, split_protocol, sizes)
            if not sizes.get("test") and not sizes.get("train"):
                raise UsageError(self._pairs_problem(role, split_protocol, None, 1, ""))
        return self._datasets[key]

    def generate(self, role: str) -> float | None:
        """Generates a synthetic role's data where its root does not hold it yet (the same
        call :func:`oca_bench.data.build.build_source_datasets` makes, which then finds it
        done); returns the seconds it took and records them in :attr:`generated` (None: real
        data, or already there)."""
        cfg = self.config(role)
        if not cfg["synthetic"] or role in self.generated:
            return self.generated.get(role)
        from oca_bench.data.synthetic.cache import MARKER, ensure_synthetic

        marker = Path(cfg["root"]) / MARKER
        before = marker.read_bytes() if marker.is_file() else None
        t0 = time.perf_counter()
        ensure_synthetic(
            cfg["root"],
            cfg["format"],
            domain=cfg["domain"],
            scenes=int(cfg["scenes"]),
            frames=int(cfg["frames"]),
            seed=int(cfg["seed"]),
            image_hw=tuple(int(v) for v in self.scale["data"]["image_hw"]),
            sequences_per_scene=int(cfg["sequences_per_scene"]),
            processes=self.processes,
        )
        seconds = time.perf_counter() - t0
        if (marker.read_bytes() if marker.is_file() else None) == before:
            return None  # there already
        self.generated[role] = seconds
        log.info(
            "data %s: generated %d scenes x %d sequences x %d frames of synthetic %s data in "
            "%.1f s",
            role,
            int(cfg["scenes"]),
            int(cfg["sequences_per_scene"]),
            int(cfg["frames"]),
            cfg["domain"],
            seconds,
        )
        return seconds

    def check_pairs(self, need: dict[tuple[str, str], int], min_key: str) -> dict:
        """Builds (or loads from the pair cache) the pairs of every ``(role, split)`` of
        ``need`` (in its order), each with the role's :meth:`split_protocol`; a split holding
        fewer pairs than its minimum, or data that cannot be read, is a one-line
        :class:`UsageError` naming the role's data key, what it found and the fix (``min_key``:
        the setting a minimum above one comes from). Returns ``"role:split" -> pairs``."""
        from oca_bench.data.errors import DatasetError

        out = {}
        for (role, split), minimum in need.items():
            protocol = self.split_protocol(role)
            try:
                n = len(self.datasets(role, protocol)[split])
            except DatasetError as e:
                raise UsageError(f"{self._where(role)}: {e}") from None
            if n < minimum:
                raise UsageError(self._pairs_problem(role, protocol, split, minimum, min_key))
            out[f"{role}:{split}"] = n
        return out

    def _where(self, role: str) -> str:
        """The data key of a role's pairs: ``<key>.root=DIR``, or its synthetic data's."""
        cfg, key = self.config(role), role_key(role)
        if cfg["synthetic"]:
            return f"{key} (synthetic {cfg['domain']} data in {cfg['root']})"
        return f"{key}.root={cfg['root']}"

    def _pairs_problem(
        self, role: str, protocol: str, split: str | None, minimum: int, min_key: str
    ) -> str:
        """The one line for a role whose ``split`` (None: every split) holds too few pairs."""
        from oca_bench.data.build import describe_pairs

        cfg, key = self.config(role), role_key(role)
        ds = self._datasets.get(f"{role}:{protocol}") or {}
        sizes = {s: len(d) for s, d in ds.items()}
        skips = dict(getattr(getattr(ds.get("train"), "skips", None), "counts", {}) or {})
        found, fix = describe_pairs(cfg["format"], cfg["root"], sizes, skips, key, split, protocol)
        if split is None:
            head = f"no pairs at all (split_protocol={protocol})"
        else:
            need = f"; needs >= {minimum}" + (f" ({min_key})" if min_key and minimum > 1 else "")
            head = f"{sizes.get(split, 0)} {split} pairs (split_protocol={protocol}{need})"
            if split == "test" and minimum > 1 and min_key:
                fix = f"{fix}, or lower {min_key}"
        return f"{self._where(role)}: {head}: {found}; {fix}"

    def collate(self):
        from oca_bench.data.collate import PyramidCollate, calibrate_neighbors

        d = self.scale["data"]
        kw = {  # the model's pyramid settings equal these (scale.model interpolates them)
            "num_stages": int(d["num_stages"]),
            "base_voxel_m": float(d["base_voxel_m"]),
            "radius_factor": float(d["radius_factor"]),
        }
        if self._neighbor_limits is None and d.get("neighbor_limits") is not None:
            self._neighbor_limits = [int(v) for v in d["neighbor_limits"]]
        if self._neighbor_limits is None:
            path = self.cache_dir / "neighbors" / f"{content_key(self.identity('source'))}.json"
            if path.is_file():
                self._neighbor_limits = json.loads(path.read_text())
            else:
                train = self.datasets("source", self.split_protocol("source"))["train"]
                self._neighbor_limits = calibrate_neighbors(train, kw, max_samples=200)
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_text(path, json.dumps(self._neighbor_limits))
        return PyramidCollate(neighbor_limits=self._neighbor_limits, **kw)

    def _split(self, role: str, split_protocol: str, split: str, limit: int | None):
        """The pairs of one split, ``limit`` evenly spaced ones where it holds more."""
        from torch.utils.data import Subset

        ds = self.datasets(role, split_protocol)[split]
        if limit is not None and len(ds) > limit:
            step = len(ds) / limit
            ds = Subset(ds, [int(i * step) for i in range(limit)])
        if len(ds) == 0:
            raise ValueError(f"data {role} ({split_protocol}): the {split} split is empty")
        return ds

    def loader(
        self,
        role: str,
        split_protocol: str,
        split: str,
        shuffle: bool,
        limit: int | None,
        seed: int | None = None,
    ):
        """A DataLoader of one split; ``seed`` (default: the run's) orders the shuffle."""
        import torch
        from torch.utils.data import DataLoader

        ds = self._split(role, split_protocol, split, limit)
        g = torch.Generator().manual_seed(self.seed if seed is None else seed)
        return DataLoader(
            ds,
            batch_size=1,
            shuffle=shuffle,
            collate_fn=self.collate(),
            num_workers=self.num_workers,
            worker_init_fn=seed_worker,
            generator=g,
        )

    def eval_batches_key(self, role: str, split_protocol: str, split: str, limit) -> str:
        """What makes an evaluation's collated batches (:meth:`eval_loader`): the role's data
        identity, split protocol, split, pair cap, data seed, whether the pairs carry GT
        pixel-point pairs, the collate's settings (neighbour limits included) and the
        training code's identity (the data pipeline's files among it)."""
        from oca_bench.models.losses import MatrLoss
        from oca_bench.run.code_identity import code_identity

        collate = self.collate()
        fine_patches = self.scale["model"]["loss"].get("fine_patches")
        return content_key(
            {
                "data": self.identity(role),
                "split_protocol": split_protocol,
                "split": split,
                "limit": limit,
                "seed": self.seed,
                "gt_correspondences": MatrLoss.uses_gt_correspondences(fine_patches),
                "collate": {
                    "num_stages": collate.num_stages,
                    "base_voxel_m": collate.base_voxel_m,
                    "radius_factor": collate.radius_factor,
                    "neighbor_limits": collate.neighbor_limits,
                },
                "code": code_identity()["train"],
            }
        )

    def eval_loader(self, role: str, split_protocol: str, split: str, limit: int | None):
        """:meth:`loader` of one split in order (no shuffle) for an evaluation pass, its
        collated batches kept in :attr:`batch_cache` under :meth:`eval_batches_key`, so the
        next pass of this process over the same pairs reads no file and builds no pyramid
        (:mod:`oca_bench.run.batch_cache`). The same batches in the same order as
        ``loader(role, split_protocol, split, False, limit)``."""
        from torch.utils.data import DataLoader

        from oca_bench.run.batch_cache import identity

        key = self.eval_batches_key(role, split_protocol, split, limit)
        ds = self.batch_cache.dataset(
            key, self._split(role, split_protocol, split, limit), self.collate()
        )
        return DataLoader(
            ds,
            batch_size=None,
            shuffle=False,
            collate_fn=identity,
            num_workers=self.num_workers,
            worker_init_fn=seed_worker,
        )

    def stage_loaders(self, stage_cfg: dict) -> tuple:
        """(train loader, None) of a stage (:func:`oca_bench.run.chain.stage_config`)."""
        tr, split = stage_cfg["train"], stage_cfg["data"]["split"]
        seed = stage_seed(stage_cfg)
        return self.loader(tr["role"], split, "train", True, tr["max_pairs"], seed), None


__all__ = ["DataRoles", "role_key"]
