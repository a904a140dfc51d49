"""Pair datasets, the point-pyramid collate, neighbour calibration and the LightningDataModule.

``PairDataset[i]`` (numpy, batch size 1 as 2D3D-MATR) returns a dict:

- ``"scene"`` str, ``"pair_id"`` str, ``"overlap"`` float
- ``"image"`` float32 (3, H, W) RGB in [0, 1]; ``"depth_m"`` float32 (H, W), 0 = invalid
  (values > ``max_depth_m`` = 6 m set to 0); ``"K"`` float32 (3, 3) for that size
- ``"points"`` float32 (N, 3) in the cloud's own frame, N <= ``max_points`` (a random subset
  taken first), ordered spatially (20 cm cells) for faster neighbour search; ``"feats"``
  float32 (N, 1) ones
- ``"T_cam_cloud"`` float32 (4, 4) (cloud -> camera)
- ``"gt_corr_uv"`` int64 (C, 2) pixels (u, v) and ``"gt_corr_idx"`` int64 (C,) point indices:
  mutual nearest neighbours in 3D between the back-projected valid depth pixels and the cloud
  moved by the ground truth, kept when the 3D distance < ``corr_radius_3d_m`` and the pixel is
  within ``corr_radius_2d_px`` of the point's (truncated) projection (matr.md 1.3; the
  fractional-row quirk of vision3d's back-projection is not reproduced). With
  ``gt_correspondences=False`` both keys are left out (for losses that do not use them).

Training augmentation (``augment=True``, matr.md 1.2): a rotation about the cloud centroid by
an angle uniform in [0, ``aug_rotation_rad``] (axis from phi, theta uniform), a Gaussian
translation (std ``aug_translation_std_m`` per axis), then uniform jitter of
+-``aug_jitter_m``/2; the ground truth becomes ``T_cam_cloud @ inv(T_aug)``.

Random draws are a function of (``seed``, index) only (the point subset of an un-augmented
split), and with augmentation of (``seed``, index, epoch, how often the index was drawn in that
epoch): ``set_epoch(e)`` (called by :class:`oca_bench.lit.I2PLitModule` at each training
epoch's start) re-keys them, so the same run gives the same samples whatever ran before in the
process, whether the neighbour calibration ran or came from its cache, and with any number of
loader workers (persistent workers, which never see ``set_epoch``, keep counting draws).

``PyramidCollate`` turns a one-sample list into torch tensors plus the KPConv pyramid
(``points_list``, ``neighbors_list``, ``subsampling_list``, ``upsampling_list``; see
:func:`oca_bench.data.point_pyramid.build_pyramid`). ``calibrate_neighbors`` picks the neighbour
limits (matr.md 2.3). ``build_pair_datasets`` is the entry point for the experiment layer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from scipy.spatial import cKDTree
from torch.utils.data import DataLoader, Dataset

from oca_bench.determinism import seed_worker
from oca_bench.geometry import invert_T, make_T, transform

from .errors import (
    EmptyFragmentError,
    MissingFileError,
    NonFiniteError,
    ParseError,
    SkipCounter,
    check_on_bad_frame,
)
from .frames import FrameRef, load_frame, scale_K
from .pairs import progress_bar
from .point_pyramid import build_pyramid, grid_subsample, neighbor_counts

# ----------------------------------------------------------------------------- helpers


def resize_depth_nearest(depth: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize that samples the source pixel under each target pixel centre
    (consistent with :func:`oca_bench.data.frames.scale_K`)."""
    H, W = depth.shape
    h, w = hw
    if (h, w) == (H, W):
        return depth
    rows = np.clip(np.rint((np.arange(h) + 0.5) * H / h - 0.5).astype(int), 0, H - 1)
    cols = np.clip(np.rint((np.arange(w) + 0.5) * W / w - 0.5).astype(int), 0, W - 1)
    return depth[rows[:, None], cols[None, :]]


def gt_correspondences(
    points: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_cam_cloud: np.ndarray,
    radius_3d_m: float = 0.0375,
    radius_2d_px: float = 8.0,
) -> tuple[np.ndarray, np.ndarray]:
    """GT pixel-point pairs (module doc). Returns uv (C, 2) int64 (u, v) and idx (C,) int64."""
    v, u = np.nonzero(depth_m > 0)
    if len(u) == 0 or len(points) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    z = depth_m[v, u].astype(np.float64)
    pix3d = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    cam = transform(np.asarray(T_cam_cloud, np.float64), np.asarray(points, np.float64))
    # pixel -> nearest point, only where it is closer than radius_3d_m (the others cannot pass
    # the 3D gate); then point -> nearest pixel among those candidate pixels, which is exact
    # for every pair that passes the gate (its point's nearest pixel is a candidate)
    d_pix, nn_pix = cKDTree(cam).query(pix3d, k=1, distance_upper_bound=radius_3d_m)
    cand = np.nonzero(np.isfinite(d_pix))[0]
    if len(cand) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    pts = np.unique(nn_pix[cand])
    _, nn_cand = cKDTree(pix3d[cand]).query(cam[pts], k=1)
    nn_pt = np.full(len(cam), -1, np.int64)
    nn_pt[pts] = cand[nn_cand]
    keep = np.zeros(len(pix3d), bool)
    keep[cand] = nn_pt[nn_pix[cand]] == cand
    pi = np.nonzero(keep)[0]
    qi = nn_pix[pi]
    q = cam[qi]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = np.stack(
            [q[:, 0] / q[:, 2] * K[0, 0] + K[0, 2], q[:, 1] / q[:, 2] * K[1, 1] + K[1, 2]], 1
        )
    proj = np.trunc(proj)
    pix = np.stack([u[pi], v[pi]], 1).astype(np.float64)
    ok = (q[:, 2] > 0) & (np.linalg.norm(pix - proj, axis=1) < radius_2d_px)
    return np.stack([u[pi[ok]], v[pi[ok]]], 1).astype(np.int64), qi[ok].astype(np.int64)


def load_cloud(path: str | Path) -> np.ndarray:
    """(N, 3) float64 from a ``.npy`` cloud, with named errors for missing or bad files."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "point cloud file is missing")
    try:
        pts = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ParseError(path, f"point cloud cannot be read ({e})") from e
    if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) == 0:
        raise EmptyFragmentError(path, f"point cloud has shape {pts.shape}, expected (N>0, 3)")
    pts = pts[:, :3].astype(np.float64)
    if not np.all(np.isfinite(pts)):
        raise NonFiniteError(path, "point cloud holds nan/inf coordinates")
    return pts


def spatial_order(points: np.ndarray, cell_m: float = 0.2) -> np.ndarray:
    """Points reordered cell by cell (``cell_m`` cubes, lexicographic): neighbour searches in
    the collate then touch memory in order, which makes them ~15 % faster."""
    if len(points) == 0:
        return points
    k = np.floor((points - points.min(0)) / cell_m).astype(np.int64)
    return points[np.lexsort((k[:, 2], k[:, 1], k[:, 0]))]


def random_rigid(rng: np.random.Generator, rotation_rad: float, translation_std_m: float):
    """(3, 3) rotation and (3,) translation as 2D3D-MATR's augmentation draws them."""
    phi, theta = rng.uniform(0, 2 * np.pi), rng.uniform(0, np.pi)
    axis = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    angle = rng.uniform(0, rotation_rad)
    R, _ = cv2.Rodrigues(axis * angle)
    return R, rng.normal(0, translation_std_m, 3)


# ----------------------------------------------------------------------------- dataset


class PairDataset(Dataset):
    """Image / point-cloud pairs from pair records (:mod:`oca_bench.data.pairs` or
    :mod:`oca_bench.data.matr_pkl`). See the module doc for the sample dict."""

    def __init__(
        self,
        records: list[dict],
        *,
        fragment_dir: str | Path | None = None,
        image_hw: tuple[int, int] | None = (120, 160),
        max_points: int | None = 4096,
        augment: bool = False,
        corr_radius_3d_m: float = 0.0375,
        corr_radius_2d_px: float = 8.0,
        max_depth_m: float = 6.0,
        aug_rotation_rad: float = 0.1 * math.pi / math.sqrt(3),
        aug_translation_std_m: float = 0.1 / math.sqrt(3),
        aug_jitter_m: float = 0.005,
        seed: int = 0,
        split: str = "",
        skip_counter: SkipCounter | None = None,
        gt_correspondences: bool = True,
    ):
        self.records = list(records)
        self.gt_correspondences = bool(gt_correspondences)
        self.fragment_dir = Path(fragment_dir) if fragment_dir is not None else None
        self.image_hw = tuple(int(v) for v in image_hw) if image_hw is not None else None
        self.max_points = max_points
        self.augment = augment
        self.corr_radius_3d_m, self.corr_radius_2d_px = corr_radius_3d_m, corr_radius_2d_px
        self.max_depth_m = max_depth_m
        self.aug = (aug_rotation_rad, aug_translation_std_m, aug_jitter_m)
        self.seed = seed
        self.split = split
        self.skip_counter = skip_counter if skip_counter is not None else SkipCounter()
        self.epoch = 0
        self._draws: dict[int, int] = {}

    @property
    def skips(self) -> SkipCounter:
        """Skipped items per reason while building this dataset (all splits of one build): a
        mapping reason -> count (``dict(ds.skips)``), with ``.counts`` and ``.examples``."""
        return self.skip_counter

    @property
    def scenes(self) -> list[str]:
        return sorted({r["scene"] for r in self.records})

    def __len__(self) -> int:
        return len(self.records)

    def set_epoch(self, epoch: int) -> None:
        """Re-key the augmentation for ``epoch`` (and forget the draws counted so far)."""
        self.epoch = int(epoch)
        self._draws = {}

    def _rng(self, i: int) -> np.random.Generator:
        if not self.augment:
            return np.random.default_rng([self.seed, i])
        n = self._draws.get(i, 0)
        self._draws[i] = n + 1
        return np.random.default_rng([self.seed, i, self.epoch, n])

    def cloud_path(self, i: int) -> Path:
        f = self.records[i]["cloud_file"]
        return self.fragment_dir / f if self.fragment_dir is not None else Path(f)

    def load_points(self, i: int, rng: np.random.Generator | None = None):
        """(points (N, 3) float64 after subset + augmentation, T_cam_cloud (4, 4))."""
        rng = rng if rng is not None else self._rng(i)
        points = load_cloud(self.cloud_path(i))
        if self.max_points is not None and len(points) > self.max_points:
            points = points[rng.choice(len(points), self.max_points, replace=False)]
        T = np.asarray(self.records[i]["T_cam_cloud"], np.float64)
        if self.augment:
            R, t = random_rigid(rng, self.aug[0], self.aug[1])
            c = points.mean(0)
            T_aug = make_T(R, c - R @ c + t)
            points = transform(T_aug, points)
            T = T @ invert_T(T_aug)
            points = points + (rng.random(points.shape) - 0.5) * self.aug[2]
        return spatial_order(points), T

    def __getitem__(self, i: int) -> dict:
        rec = self.records[i]
        rng = self._rng(i)
        frame = load_frame(FrameRef.from_dict(rec["image"]))
        rgb, depth, K = frame.rgb, frame.depth_m, frame.K
        if self.image_hw is not None and rgb.shape[:2] != self.image_hw:
            h, w = self.image_hw
            H, W = depth.shape
            interp = cv2.INTER_AREA if w < W else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (w, h), interpolation=interp)
            depth = resize_depth_nearest(depth, (h, w))
            K = scale_K(K, w / W, h / H)
        depth = np.where(depth > self.max_depth_m, 0, depth).astype(np.float32)
        points, T = self.load_points(i, rng)
        sample = {
            "scene": rec["scene"],
            "pair_id": rec["pair_id"],
            "overlap": float(rec["overlap"]),
            "image": np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0,
            "depth_m": depth,
            "K": K.astype(np.float32),
            "points": points.astype(np.float32),
            "feats": np.ones((len(points), 1), np.float32),
            "T_cam_cloud": T.astype(np.float32),
        }
        if self.gt_correspondences:
            sample["gt_corr_uv"], sample["gt_corr_idx"] = gt_correspondences(
                points, depth, K, T, self.corr_radius_3d_m, self.corr_radius_2d_px
            )
        return sample


# ----------------------------------------------------------------------------- collate


class PyramidCollate:
    """Batch of ONE sample -> torch tensors + the point pyramid (module doc)."""

    def __init__(
        self,
        num_stages: int = 4,
        base_voxel_m: float = 0.025,
        radius_factor: float = 2.5,
        neighbor_limits: list[int] | None = None,
    ):
        self.num_stages = int(num_stages)
        self.base_voxel_m = float(base_voxel_m)
        self.radius_factor = float(radius_factor)
        self.neighbor_limits = list(neighbor_limits) if neighbor_limits is not None else None

    def __call__(self, batch: list[dict]) -> dict:
        if len(batch) != 1:
            raise ValueError(f"PyramidCollate takes batches of one sample, got {len(batch)}")
        s = batch[0]
        pyr = build_pyramid(
            s["points"],
            self.num_stages,
            self.base_voxel_m,
            self.radius_factor,
            self.neighbor_limits,
        )
        out = {
            "image": torch.from_numpy(s["image"]).unsqueeze(0),
            "depth_m": torch.from_numpy(s["depth_m"]).unsqueeze(0),
            "K": torch.from_numpy(s["K"]),
            "points": torch.from_numpy(s["points"]),
            "feats": torch.from_numpy(s["feats"]),
            "T_cam_cloud": torch.from_numpy(s["T_cam_cloud"]),
            "scene": s["scene"],
            "pair_id": s["pair_id"],
            "overlap": float(s["overlap"]),
        }
        for key in ("gt_corr_uv", "gt_corr_idx"):
            if key in s:
                out[key] = torch.from_numpy(s[key])
        for key, arrs in pyr.items():
            out[key] = [torch.from_numpy(np.ascontiguousarray(a)) for a in arrs]
        out["points_list"][0] = out["points"]
        return out


def calibrate_neighbors(
    dataset,
    collate_kwargs: Mapping,
    keep_ratio: float = 0.8,
    sample_threshold: int = 2000,
    max_samples: int | None = None,
) -> list[int]:
    """Neighbour limits per stage (matr.md 2.3, GeoTransformer's rule): histograms of the
    radius-neighbour counts (capped at ceil(4/3 pi (radius_factor + 1)^3)) over samples of
    ``dataset`` (its augmentation on, drawn apart from the training draws) until every stage
    has more than ``sample_threshold`` entries; the limit is the count covering ``keep_ratio``
    of the neighbourhoods. ``collate_kwargs``: :class:`PyramidCollate`'s keyword arguments
    (a pyramid setting left out takes its default there)."""
    pyramid = PyramidCollate(**collate_kwargs)
    num_stages, base, rf = pyramid.num_stages, pyramid.base_voxel_m, pyramid.radius_factor
    hist_n = int(math.ceil(4 / 3 * math.pi * (rf + 1) ** 3))
    hists = np.zeros((num_stages, hist_n), np.int64)
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    seed = int(getattr(dataset, "seed", 0))
    bar = progress_bar(n, "neighbour calibration", "sample")
    for i in range(n):
        if hasattr(dataset, "load_points"):
            # its own draws: the training samples' augmentation stays as without calibration
            points = dataset.load_points(i, np.random.default_rng([seed, i, 0x6E6231]))[0]
        else:
            points = np.asarray(dataset[i]["points"])
        pts = [np.asarray(points, np.float64)]
        for s in range(1, num_stages):
            pts.append(grid_subsample(pts[-1], base * 2**s).astype(np.float64))
        for s in range(num_stages):
            c = np.minimum(neighbor_counts(pts[s], pts[s], base * rf * 2**s), hist_n)
            hists[s] += np.bincount(c, minlength=hist_n)[:hist_n]
        bar.update()
        if np.min(hists.sum(1)) > sample_threshold:
            break
    bar.close()
    cum = np.cumsum(hists.T, axis=0)
    limits = np.sum(cum < (keep_ratio * cum[hist_n - 1, :]), axis=0)
    return [int(v) for v in limits]


# ----------------------------------------------------------------------------- datamodule


class I2PDataModule(LightningDataModule):
    """Batch-size-1 loaders over ``datasets`` ({"train", "val", "test"} -> Dataset) with one
    collate function (usually a calibrated :class:`PyramidCollate`)."""

    def __init__(
        self,
        datasets: Mapping[str, Dataset],
        collate_fn,
        num_workers: int = 0,
        shuffle_train: bool = True,
        seed: int = 0,
    ):
        super().__init__()
        self.datasets = dict(datasets)
        self.collate_fn = collate_fn
        self.num_workers = int(num_workers)
        self.shuffle_train = shuffle_train
        self.seed = int(seed)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        if split not in self.datasets:
            raise KeyError(f"I2PDataModule has no {split!r} dataset (has {sorted(self.datasets)})")
        g = torch.Generator()
        g.manual_seed(self.seed)
        return DataLoader(
            self.datasets[split],
            batch_size=1,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=self.collate_fn,
            generator=g,
            worker_init_fn=seed_worker,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.shuffle_train)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)


# ----------------------------------------------------------------------------- entry points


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
) -> dict[str, PairDataset]:
    """``{"train", "val", "test"}`` -> :class:`PairDataset` for a raw dataset (``fmt`` in
    seven_scenes / tum / scannet / rgbd_v2, pairs built and cached by :mod:`.pairs`) or for
    2D3D-MATR's preprocessed pairs (``fmt="matr_pkl"``; the fragment parameters are then unused
    and ``overlap_threshold`` filters the metadata). ``temporal_*_fraction``: the parts of
    ``split_protocol="temporal"`` (:mod:`.pairs`). All splits share one skip counter
    (``dataset.skips``). Only ``train`` is augmented."""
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
        from .matr_pkl import read_splits

        splits = read_splits(
            root, split_protocol, on_bad_frame, skips, overlap_threshold, finetune_ratio
        )
        return {
            s: PairDataset(recs, augment=augment_train and s == "train", split=s, **common)
            for s, recs in splits.items()
        }
    from .pairs import PairParams, build_pair_index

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
)


# the keys build_source_datasets reads from a data config (conf/data/*.yaml sets them all), and
# those a synthetic source (``synthetic: true``) adds
SOURCE_KEYS = ("format", "root", "synthetic", "split_protocol", "on_bad_frame", "pairs")
SYNTHETIC_KEYS = ("domain", "scenes", "frames", "sequences_per_scene", "seed")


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
    from .pairs import check_temporal_fractions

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
    is a ``ValueError`` naming it), none has a default here) and ``scale_data`` = the
    scale's ``data`` section. Keys of ``scale_data`` that are parameters of
    :func:`build_pair_datasets` (``image_hw``, ``max_points``, ``fragment_frames``,
    ``fragment_voxel_m``, ``corr_radius_3d_m``, ...) are used, ``source["pairs"]`` overrides
    them and ``split_protocol`` (when given) overrides the source's. Synthetic sources are
    generated first (:func:`oca_bench.data.synthetic.ensure_synthetic`). Unknown keys in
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
    if source["synthetic"]:
        from .synthetic import ensure_synthetic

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
