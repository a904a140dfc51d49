"""Point pyramid and collate against literal brute-force implementations on small clouds."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from oca_bench.data.dataset import PyramidCollate, calibrate_neighbors
from oca_bench.data.pyramid import build_pyramid, grid_subsample, radius_neighbors


def literal_grid(points, voxel):
    """Voxel barycentres with the grid origin floor(min / voxel) * voxel, one voxel at a time."""
    origin = np.floor(points.min(0) / voxel) * voxel
    cells = {}
    for p in points:
        key = tuple(int(k) for k in np.floor((p - origin) / voxel))
        cells.setdefault(key, []).append(p)
    return {k: np.mean(v, 0) for k, v in cells.items()}


def literal_neighbors(q, s, r, limit):
    out = np.full((len(q), limit), len(s), np.int64)
    for i, x in enumerate(q):
        d = np.sqrt(((s - x) ** 2).sum(1))
        idx = [j for j in np.argsort(d, kind="stable") if d[j] < r][:limit]
        out[i, : len(idx)] = idx
    return out


def assert_same_neighbors(got, q, s, r, limit):
    """Equal to the literal lists up to the order of equidistant points (barycentres of
    two-point voxels are exactly halfway)."""
    want = literal_neighbors(q, s, r, limit)
    assert got.shape == want.shape

    def dists(idx):
        sp = np.vstack([s, np.full((1, 3), np.inf)])
        d = np.sqrt(((sp[idx] - q[:, None]) ** 2).sum(-1))
        return np.where(idx == len(s), np.inf, d)

    np.testing.assert_allclose(dists(got), dists(want), atol=1e-6)
    assert np.all((dists(got) < r) | (got == len(s)))


def cloud(n, seed):
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) * [1.0, 0.8, 0.5] + rng.normal(0, 3, 3)).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_subsample_matches_literal(seed):
    pts = cloud(300, seed)
    voxel = 0.13
    got = grid_subsample(pts, voxel)
    want = literal_grid(pts.astype(np.float64), voxel)
    assert len(got) == len(want)
    origin = np.floor(pts.astype(np.float64).min(0) / voxel) * voxel
    for g in got:  # each barycentre lies in its voxel and equals the literal mean
        key = tuple(int(k) for k in np.floor((g - origin) / voxel))
        np.testing.assert_allclose(g, want[key], atol=1e-5)


@pytest.mark.parametrize("limit", [1, 5, 40])
def test_radius_neighbors_matches_literal(limit):
    s = cloud(200, 3)
    q = cloud(50, 4)
    q[:25] = s[:25]  # some queries on support points
    got = radius_neighbors(q, s, 0.2, limit)
    want = literal_neighbors(q.astype(np.float64), s.astype(np.float64), 0.2, limit)
    assert got.dtype == np.int64 and got.shape == (50, limit)
    np.testing.assert_array_equal(got, want)


def test_radius_neighbors_without_limit_keeps_all():
    s = cloud(150, 5)
    got = radius_neighbors(s, s, 0.25, None)
    counts = [(np.sqrt(((s - x) ** 2).sum(1)) < 0.25).sum() for x in s]
    assert got.shape[1] == max(counts)
    np.testing.assert_array_equal(got, literal_neighbors(s, s, 0.25, max(counts)))


def test_build_pyramid_against_literal():
    pts = cloud(400, 6)
    base, rf, limits = 0.05, 2.5, [12, 10, 8, 6]
    pyr = build_pyramid(pts, 4, base, rf, limits)
    P = pyr["points_list"]
    assert len(P) == 4 and len(pyr["neighbors_list"]) == 4
    assert len(pyr["subsampling_list"]) == 3 and len(pyr["upsampling_list"]) == 3
    np.testing.assert_array_equal(P[0], pts)
    for i in range(1, 4):
        want = literal_grid(P[i - 1].astype(np.float64), base * 2**i)
        assert len(P[i]) == len(want)
        assert len(P[i]) < len(P[i - 1])
    for i in range(4):
        r = base * rf * 2**i
        assert_same_neighbors(pyr["neighbors_list"][i], P[i], P[i], r, limits[i])
        if i < 3:
            assert_same_neighbors(pyr["subsampling_list"][i], P[i + 1], P[i], r, limits[i])
            assert_same_neighbors(pyr["upsampling_list"][i], P[i], P[i + 1], 2 * r, limits[i + 1])


def sample(n=300, seed=0):
    pts = cloud(n, seed)
    return {
        "scene": "s",
        "pair_id": "p",
        "overlap": 0.7,
        "image": np.zeros((3, 24, 32), np.float32),
        "depth_m": np.ones((24, 32), np.float32),
        "K": np.eye(3, dtype=np.float32),
        "points": pts,
        "feats": np.ones((n, 1), np.float32),
        "T_cam_cloud": np.eye(4, dtype=np.float32),
        "gt_corr_uv": np.zeros((5, 2), np.int64),
        "gt_corr_idx": np.arange(5),
    }


def test_collate_contract():
    out = PyramidCollate(4, 0.05, 2.5, [10, 9, 8, 7])([sample()])
    assert out["image"].shape == (1, 3, 24, 32) and out["depth_m"].shape == (1, 24, 32)
    assert out["K"].shape == (3, 3) and out["T_cam_cloud"].shape == (4, 4)
    assert out["points"].dtype == torch.float32 and out["feats"].shape == (300, 1)
    assert out["gt_corr_uv"].dtype == torch.int64 and out["gt_corr_idx"].dtype == torch.int64
    assert out["scene"] == "s" and out["pair_id"] == "p" and out["overlap"] == 0.7
    assert out["points_list"][0] is out["points"]
    for i, nb in enumerate(out["neighbors_list"]):
        assert nb.dtype == torch.int64 and nb.shape == (
            len(out["points_list"][i]),
            [10, 9, 8, 7][i],
        )
        assert int(nb.max()) <= len(out["points_list"][i])
    for i, sub in enumerate(out["subsampling_list"]):
        assert sub.shape[0] == len(out["points_list"][i + 1])
        assert int(sub.max()) <= len(out["points_list"][i])
    for i, up in enumerate(out["upsampling_list"]):
        assert up.shape == (len(out["points_list"][i]), [10, 9, 8, 7][i + 1])
    with pytest.raises(ValueError, match="one sample"):
        PyramidCollate()([sample(), sample()])


class _Clouds:
    def __init__(self, clouds):
        self.clouds = clouds

    def __len__(self):
        return len(self.clouds)

    def __getitem__(self, i):
        return {"points": self.clouds[i]}


def test_calibrate_neighbors_matches_literal_histogram():
    clouds = [cloud(250, s) for s in range(4)]
    base, rf, keep = 0.05, 2.5, 0.8
    got = calibrate_neighbors(
        _Clouds(clouds),
        dict(num_stages=3, base_voxel_m=base, radius_factor=rf),
        keep_ratio=keep,
        sample_threshold=10**9,
    )
    hist_n = math.ceil(4 / 3 * math.pi * (rf + 1) ** 3)
    counts = [[], [], []]
    for c in clouds:
        P = [c.astype(np.float64)]
        for i in (1, 2):
            P.append(np.array(list(literal_grid(P[-1], base * 2**i).values())))
        for i in range(3):
            r = base * rf * 2**i
            counts[i] += [
                min(int((np.sqrt(((P[i] - x) ** 2).sum(1)) < r).sum()), hist_n) for x in P[i]
            ]
    want = []
    for i in range(3):
        c = np.array([v for v in counts[i] if v < hist_n])  # the histogram has hist_n bins
        # the smallest limit whose cumulative count reaches keep * total
        want.append(int(sum(np.sum(c <= k) < keep * len(c) for k in range(hist_n))))
    assert got == want
