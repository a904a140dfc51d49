"""The pair dataset: one image / point-cloud pair per index, with its ground truth.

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
  within ``corr_radius_2d_px`` of the point's (truncated) projection (docs/reference.md M1.3; the
  fractional-row quirk of vision3d's back-projection is not reproduced). With
  ``gt_correspondences=False`` both keys are left out (for losses that do not use them).

Training augmentation (``augment=True``, docs/reference.md M1.2): a rotation about the cloud
centroid by an angle uniform in [0, ``aug_rotation_rad``] (axis from phi, theta uniform), a
Gaussian translation (std ``aug_translation_std_m`` per axis), then uniform jitter of
+-``aug_jitter_m``/2; the ground truth becomes ``T_cam_cloud @ inv(T_aug)``.

Random draws are a function of (``seed``, index) only (the point subset of an un-augmented
split), and with augmentation of (``seed``, index, epoch, how often the index was drawn in that
epoch): ``set_epoch(e)`` (called by :class:`oca_bench.models.lit.I2PLitModule` at each training
epoch's start) re-keys them, so the same run gives the same samples whatever ran before in the
process, whether the neighbour calibration ran or came from its cache, and with any number of
loader workers (persistent workers, which never see ``set_epoch``, keep counting draws).

Batches: :mod:`oca_bench.data.collate`; building the splits: :mod:`oca_bench.data.build`.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree
from torch.utils.data import Dataset

from oca_bench.data.errors import (
    EmptyFragmentError,
    MissingFileError,
    NonFiniteError,
    ParseError,
    SkipCounter,
)
from oca_bench.data.frames import FrameRef, load_frame, scale_K
from oca_bench.geometry import invert_T, make_T, transform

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
    :mod:`oca_bench.data.formats.matr_pkl`). See the module doc for the sample dict."""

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


# ----------------------------------------------------------------------------- entry points
