"""One pair as a model batch: :class:`PyramidCollate` turns a one-sample list of
:class:`~oca_bench.data.pair_dataset.PairDataset` items into torch tensors plus the KPConv
pyramid (``points_list``, ``neighbors_list``, ``subsampling_list``, ``upsampling_list``;
:func:`oca_bench.data.point_pyramid.build_pyramid`), and :func:`calibrate_neighbors` picks the
pyramid's neighbour limits from a dataset (docs/reference.md M2.3)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch

from oca_bench.data.pairs import progress_bar
from oca_bench.data.point_pyramid import build_pyramid, grid_subsample, neighbor_counts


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
    """Neighbour limits per stage (docs/reference.md M2.3, GeoTransformer's rule): histograms of the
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
