"""The data layer's entry points: :func:`build_pair_datasets` (a raw-format root -> train / val
/ test :class:`~oca_bench.data.pair_dataset.PairDataset`, through the pair index of
:mod:`oca_bench.data.pairs` or 2D3D-MATR's pickled pairs) and :func:`build_source_datasets`
(a data config: generates a synthetic source first). The settings they take are derived from
their signatures (:data:`PAIR_SETTINGS`, :data:`DATA_LAYER_KEYS`), so that
:func:`check_data_settings` rejects any key they would ignore."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from oca_bench.data.errors import (
    SkipCounter,
    check_on_bad_frame,
)

if TYPE_CHECKING:  # torch's import waits for the first dataset (preflight reads this module)
    from oca_bench.data.pair_dataset import PairDataset


def build_pair_datasets(
    fmt: str,
    root: str | Path,
    *,
    split_protocol: str = "official",
    image_hw: tuple[int, int] | None = (120, 160),
    max_points: int | None = 4096,
    fragment_frames: int = 25,
    fragment_stride: int | None = None,
    fragment_voxel_m: float = 0.01,
    image_stride: int = 5,
    max_image_offset: int = 25,
    overlap_threshold: float = 0.5,
    overlap_radius_m: float = 0.05,
    max_pairs_per_fragment: int = 4,
    min_fragment_points: int = 200,
    max_depth_m: float = 6.0,
    corr_radius_3d_m: float = 0.0375,
    corr_radius_2d_px: float = 8.0,
    augment_train: bool = True,
    gt_correspondences: bool = True,
    val_fraction: float = 0.1,
    finetune_ratio: int = 10,
    temporal_train_fraction: float = 0.7,
    temporal_test_fraction: float = 0.3,
    cache_dir: str | Path,
    on_bad_frame: str = "skip",
    seed: int = 0,
    reader_options: Mapping | None = None,
) -> dict[str, PairDataset]:
    """``{"train", "val", "test"}`` -> :class:`PairDataset` for a raw dataset (``fmt`` in
    seven_scenes / tum / scannet / rgbd_v2, pairs built and cached by :mod:`.pairs`) or for
    2D3D-MATR's preprocessed pairs (``fmt="matr_pkl"``; the fragment parameters are then unused
    and ``overlap_threshold`` filters the metadata). ``temporal_*_fraction``: the parts of
    ``split_protocol="temporal"`` (:mod:`.pairs`). ``reader_options``: the format reader's own
    options (TUM: ``intrinsics``; :func:`~oca_bench.data.pairs.reader_options`), in the pair
    index key. All splits share one skip counter (``dataset.skips``). Only ``train`` is
    augmented."""
    from oca_bench.data.pair_dataset import PairDataset

    check_on_bad_frame(on_bad_frame)
    skips = SkipCounter()
    common = dict(
        image_hw=image_hw,
        max_points=max_points,
        corr_radius_3d_m=corr_radius_3d_m,
        corr_radius_2d_px=corr_radius_2d_px,
        max_depth_m=max_depth_m,
        seed=seed,
        skip_counter=skips,
        gt_correspondences=gt_correspondences,
    )
    if fmt == "matr_pkl":
        from oca_bench.data.formats.matr_pkl import read_splits

        splits = read_splits(
            root, split_protocol, on_bad_frame, skips, overlap_threshold, finetune_ratio
        )
        return {
            s: PairDataset(recs, augment=augment_train and s == "train", split=s, **common)
            for s, recs in splits.items()
        }
    from oca_bench.data.pairs import PairParams, build_pair_index

    params = PairParams(
        fragment_frames=fragment_frames,
        fragment_stride=fragment_stride,
        fragment_voxel_m=fragment_voxel_m,
        min_fragment_points=min_fragment_points,
        image_stride=image_stride,
        max_image_offset=max_image_offset,
        overlap_threshold=overlap_threshold,
        overlap_radius_m=overlap_radius_m,
        max_pairs_per_fragment=max_pairs_per_fragment,
        max_depth_m=max_depth_m,
    )
    index = build_pair_index(
        fmt,
        root,
        split_protocol=split_protocol,
        params=params,
        cache_dir=cache_dir,
        on_bad_frame=on_bad_frame,
        val_fraction=val_fraction,
        finetune_ratio=finetune_ratio,
        temporal_fractions=(temporal_train_fraction, temporal_test_fraction),
        reader=reader_options,
    )
    for reason, n in index["skips"].items():
        skips.counts[reason] += n
    skips.examples.update(index.get("skip_examples", {}))
    frag_dir = Path(index["dir"]) / "fragments"
    out = {}
    for s in ("train", "val", "test"):
        recs = [r for r in index["records"] if r["split"] == s]
        out[s] = PairDataset(
            recs, fragment_dir=frag_dir, augment=augment_train and s == "train", split=s, **common
        )
    return out


def _parameters(fn) -> tuple[str, ...]:
    import inspect

    return tuple(inspect.signature(fn).parameters)


def _keyword_defaults(fn) -> dict:
    """A function's keyword defaults."""
    import inspect

    return {
        k: p.default
        for k, p in inspect.signature(fn).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


# build_pair_datasets arguments that build_source_datasets sets itself (from the source node's
# own keys or its caller), so neither source.pairs nor scale.data may carry them
SET_BY_CALLER = (
    "fmt",
    "root",
    "cache_dir",
    "split_protocol",
    "on_bad_frame",
    "seed",
    "gt_correspondences",
    "reader_options",
)


# the settings source.pairs may override and scale.data may set
PAIR_SETTINGS = tuple(k for k in _parameters(build_pair_datasets) if k not in SET_BY_CALLER)


# scale.data keys read elsewhere in the data layer: the synthetic generator's sizes
# (conf/data/synthetic.yaml) and the point pyramid of the collate (experiment.collate)
DATA_LAYER_KEYS = (
    "synthetic_scenes",
    "synthetic_sequences",
    "synthetic_frames",
    "num_stages",
    "base_voxel_m",
    "radius_factor",
    "neighbor_limits",
)


# the keys build_source_datasets reads from a data config (conf/data/*.yaml sets them all), and
# those a synthetic source (``synthetic: true``) adds
SOURCE_KEYS = ("format", "root", "synthetic", "split_protocol", "on_bad_frame", "pairs")


SYNTHETIC_KEYS = ("domain", "scenes", "frames", "sequences_per_scene", "seed")


# format -> the data-config keys that are options of its reader (passed as reader_options; each
# may be absent: the reader's default, oca_bench.data.pairs.reader_options)
READER_KEYS = {"tum": ("intrinsics",)}


def check_data_settings(source: Mapping, scale_data: Mapping, name: str = "source") -> None:
    """A ``ValueError`` naming the first unknown key of ``<name>.pairs`` (valid:
    :data:`PAIR_SETTINGS`) or of ``scale.data`` (valid: :data:`PAIR_SETTINGS` and
    :data:`DATA_LAYER_KEYS`): a typo is an error, never a setting silently ignored."""
    for key in dict(source["pairs"] or {}):
        if key not in PAIR_SETTINGS:
            raise ValueError(
                f"{name}.pairs.{key}: unknown pair setting (valid: {', '.join(PAIR_SETTINGS)})"
            )
    for key in dict(scale_data or {}):
        if key not in PAIR_SETTINGS and key not in DATA_LAYER_KEYS:
            valid = ", ".join(PAIR_SETTINGS + DATA_LAYER_KEYS)
            raise ValueError(f"scale.data.{key}: unknown data setting (valid: {valid})")
    _check_temporal_settings(source, scale_data, name)


TEMPORAL_KEYS = ("temporal_train_fraction", "temporal_test_fraction")


def _check_temporal_settings(source: Mapping, scale_data: Mapping, name: str) -> None:
    """The temporal split's fractions as :func:`build_source_datasets` will pass them (the
    defaults, then ``scale.data``, then ``<name>.pairs``), checked by
    :func:`~oca_bench.data.pairs.check_temporal_fractions`; the message names the keys set."""
    from oca_bench.data.pairs import check_temporal_fractions

    defaults = _keyword_defaults(build_pair_datasets)
    value = {k: defaults[k] for k in TEMPORAL_KEYS}
    where: dict[str, str] = {}
    for prefix, node in (("scale.data", scale_data), (f"{name}.pairs", source.get("pairs"))):
        for k in TEMPORAL_KEYS:
            if k in dict(node or {}):
                value[k], where[k] = node[k], f"{prefix}.{k}"
    for k in where:
        if isinstance(value[k], bool) or not isinstance(value[k], (int, float)):
            raise ValueError(f"{where[k]}={value[k]!r}: expected a number in (0, 1)")
    try:
        check_temporal_fractions(*(float(value[k]) for k in TEMPORAL_KEYS))
    except ValueError as e:
        keys = ", ".join(f"{where[k]}={value[k]}" for k in TEMPORAL_KEYS if k in where)
        raise ValueError(f"{keys}: {e}") from None


def build_source_datasets(
    source: Mapping,
    scale_data: Mapping,
    *,
    cache_dir: str | Path,
    split_protocol: str | None = None,
    seed: int = 0,
    gt_correspondences: bool = True,
    name: str = "source",
) -> dict[str, PairDataset]:
    """Datasets from plain config dicts: ``source`` = a ``conf/data/*.yaml`` node (``format``,
    ``root``, ``synthetic`` (bool), ``split_protocol``, ``on_bad_frame``, ``pairs: {...}``, and
    for a synthetic source ``domain``, ``scenes``, ``frames``, ``sequences_per_scene``,
    ``seed``; every one required (:data:`SOURCE_KEYS`, :data:`SYNTHETIC_KEYS`; a missing one
    is a ``ValueError`` naming it), none has a default here; a format's reader keys
    (:data:`READER_KEYS`, TUM's ``intrinsics``) may be absent: the reader's default) and
    ``scale_data`` = the scale's ``data`` section. Keys of ``scale_data`` that are parameters of
    :func:`build_pair_datasets` (``image_hw``, ``max_points``, ``fragment_frames``,
    ``fragment_voxel_m``, ``corr_radius_3d_m``, ...) are used, ``source["pairs"]`` overrides
    them and ``split_protocol`` (when given) overrides the source's. Synthetic sources are
    generated first (:func:`oca_bench.data.synthetic.cache.ensure_synthetic`). Unknown keys in
    ``source["pairs"]`` or ``scale_data`` are a ``ValueError`` (:func:`check_data_settings`;
    ``name`` is the source's config key in the message, e.g. ``targets.scannet``)."""
    check_data_settings(source, scale_data, name)
    wanted = SOURCE_KEYS + (SYNTHETIC_KEYS if source.get("synthetic") else ())
    missing = [k for k in wanted if k not in source]
    if missing:
        raise ValueError(
            f"{name}: no {', '.join(missing)} (a data config sets every one of "
            f"{', '.join(wanted)}; see conf/data/*.yaml)"
        )
    fmt, root = source["format"], source["root"]
    kwargs = {k: v for k, v in dict(scale_data).items() if k in PAIR_SETTINGS}
    kwargs.update(dict(source["pairs"] or {}))
    if kwargs.get("image_hw") is not None:
        kwargs["image_hw"] = tuple(int(v) for v in kwargs["image_hw"])
    kwargs["split_protocol"] = split_protocol or source["split_protocol"]
    kwargs["on_bad_frame"] = source["on_bad_frame"]
    kwargs["seed"] = seed
    kwargs["gt_correspondences"] = gt_correspondences
    kwargs["reader_options"] = {k: source[k] for k in READER_KEYS.get(fmt, ()) if k in source}
    if source["synthetic"]:
        from oca_bench.data.synthetic.cache import ensure_synthetic

        root = ensure_synthetic(
            root,
            fmt,
            domain=source["domain"],
            scenes=int(source["scenes"]),
            frames=int(source["frames"]),
            seed=int(source["seed"]),
            image_hw=tuple(int(v) for v in scale_data["image_hw"]),
            sequences_per_scene=int(source["sequences_per_scene"]),
        )
    return build_pair_datasets(fmt, root, cache_dir=cache_dir, **kwargs)


# what a raw format's sequences look like under its root (conf/data/<fmt>.yaml), for messages
SEQUENCE_LAYOUT = {
    "seven_scenes": "<scene>/seq-XX folders (or frame-*.pose.txt frames)",
    "tum": "sequence folders with rgb.txt",
    "scannet": "sceneXXXX_XX folders",
    "rgbd_v2": "imgs/scene_XX folders",
}


def describe_pairs(
    fmt: str,
    root: str | Path,
    sizes: Mapping[str, int],
    skips: Mapping[str, int],
    key: str,
    split: str | None = None,
    split_protocol: str = "official",
) -> tuple[str, str]:
    """``(what was found, the fix)`` for a root whose ``split`` (None: every split) came out
    too small: ``sizes`` the pairs per split, ``skips`` the frames skipped per reason, ``key``
    the data config's key (``targets.tum``), ``split_protocol`` the split that was made. A
    root that holds no sequences says so, and where the format recognises it as one sequence
    folder itself (TUM: it holds ``rgb.txt``), names its parent as the root to use."""
    from oca_bench.data.errors import DatasetError

    counts = ", ".join(f"{s} {n}" for s, n in sizes.items()) or "none"
    skipped = ", ".join(f"{n} {r}" for r, n in sorted(skips.items()) if n)
    skipped = f" (skipped: {skipped})" if skipped else ""
    if fmt == "matr_pkl":
        found = f"the metadata in {Path(root) / 'metadata'} gives pairs {counts}{skipped}"
        return found, f"check {key}.root and {key}.pairs.overlap_threshold"
    from oca_bench.data.frames import list_sequences

    no_sequences = sequences_problem(fmt, root, key)
    if no_sequences is not None:
        return no_sequences
    try:
        seqs = list_sequences(fmt, root)
    except DatasetError as e:  # pragma: no cover - sequences_problem has said so
        return str(e), f"point {key}.root at a {fmt} dataset"
    found = f"{len(seqs)} sequence(s) under {root} gave pairs {counts}{skipped}"
    if split is not None and any(sizes.values()):
        if split_protocol == "finetune":  # the fine-tuning protocol's, whatever the config says
            return found, "more frames or sequences (finetune cuts each sequence's pairs 1:10)"
        other = "temporal" if key == "source" else "temporal, or all for a target never trained on"
        return found, f"a split that gives {split} more pairs ({key}.split_protocol={other})"
    return found, (
        f"check the frames (docs/faults.md) or lower {key}.pairs.overlap_threshold / "
        "scale.data.fragment_frames"
    )


def sequences_problem(fmt: str, root: str | Path, key: str) -> tuple[str, str] | None:
    """``(what was found, the fix)`` where the raw-format root ``root`` holds no sequence (a
    folder listing only, nothing is read: the command line's preflight asks it too), naming
    the parent to use where the format recognises ``root`` as one sequence folder itself
    (TUM: it holds ``rgb.txt``); None where it holds sequences, or for 2D3D-MATR's pickles."""
    from oca_bench.data.errors import DatasetError
    from oca_bench.data.frames import FORMATS, format_module, list_sequences

    if fmt not in FORMATS:
        return None
    layout = f"point {key}.root at the folder that holds the {SEQUENCE_LAYOUT[fmt]}"
    try:
        if list_sequences(fmt, root):
            return None
    except DatasetError as e:
        return str(e), layout
    found = f"no {SEQUENCE_LAYOUT[fmt]} under {root}"
    parent_of = getattr(format_module(fmt), "sequence_folder_parent", None)
    parent = parent_of(Path(root)) if parent_of is not None else None
    if parent is not None:
        return f"{found}; it is a sequence folder itself", f"use its parent: {key}.root={parent}"
    return found, layout
