"""Point pyramid and collate against literal brute-force implementations on small clouds.

Every test runs on both backends of the neighbour lists: the compiled kernel (skipped where it
was not built) and the numpy / scipy / Open3D path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from oca_bench.data import point_pyramid as pyramid
from oca_bench.data.collate import PyramidCollate, calibrate_neighbors
from oca_bench.data.point_pyramid import build_pyramid, grid_subsample, radius_neighbors

_KERNEL = pyramid._radius


@pytest.fixture(params=["compiled", "numpy"], autouse=True)
def backend(request, monkeypatch):
    if request.param == "compiled" and _KERNEL is None:
        pytest.skip("the compiled kernel is not built")
    monkeypatch.setattr(pyramid, "_radius", _KERNEL if request.param == "compiled" else None)
    assert pyramid.backend() == request.param
    return request.param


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


def assert_pyramid_lists(pyr, P, base, rf, limits):
    """Every neighbour / subsampling / upsampling list of ``pyr`` equals the literal one on the
    level points ``P`` (radii base * rf * 2**i, upsampling at twice that)."""
    n = len(P)
    for i in range(n):
        r = base * rf * 2**i
        assert_same_neighbors(pyr["neighbors_list"][i], P[i], P[i], r, limits[i])
        if i < n - 1:
            assert_same_neighbors(pyr["subsampling_list"][i], P[i + 1], P[i], r, limits[i])
            assert_same_neighbors(pyr["upsampling_list"][i], P[i], P[i + 1], 2 * r, limits[i + 1])


def cloud(n, seed):
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) * [1.0, 0.8, 0.5] + rng.normal(0, 3, 3)).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("voxel", [0.13, 0.004])  # a dense voxel-key table; np.unique (sparse)
def test_grid_subsample_matches_literal(seed, voxel):
    pts = cloud(300, seed)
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


def test_grid_subsample_keeps_voxel_key_order():
    pts = cloud(2000, 7)
    for voxel in (0.05, 0.002):  # both key paths
        got = grid_subsample(pts, voxel)
        p = pts.astype(np.float64)
        origin = np.floor(p.min(0) / voxel) * voxel
        keys = np.floor((got.astype(np.float64) - origin) / voxel).astype(np.int64)
        assert len({tuple(k) for k in keys}) == len(got)
        order = np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))
        np.testing.assert_array_equal(order, np.arange(len(got)))


@pytest.mark.parametrize(
    "n, limits",
    [
        (400, [12, 10, 8, 6]),
        (400, [12, 2, 2, 2]),  # truncated upsampling: the subsampling lists need a re-search
        (3000, [40, 30, 20, 10]),
        (300, [1, 1, 1, 1]),
    ],
)
def test_build_pyramid_against_literal(n, limits):
    pts = cloud(n, 6)
    base, rf = 0.05, 2.5
    pyr = build_pyramid(pts, 4, base, rf, limits)
    P = pyr["points_list"]
    assert len(P) == 4 and len(pyr["neighbors_list"]) == 4
    assert len(pyr["subsampling_list"]) == 3 and len(pyr["upsampling_list"]) == 3
    np.testing.assert_array_equal(P[0], pts)
    for i in range(1, 4):
        want = literal_grid(P[i - 1].astype(np.float64), base * 2**i)
        assert len(P[i]) == len(want)
        assert len(P[i]) < len(P[i - 1])
    assert_pyramid_lists(pyr, P, base, rf, limits)
    for key in ("neighbors_list", "subsampling_list", "upsampling_list"):
        assert all(a.dtype == np.int64 and a.flags["C_CONTIGUOUS"] for a in pyr[key])


def test_build_pyramid_without_limits_keeps_all():
    pts = cloud(300, 8)
    base, rf = 0.05, 2.5
    pyr = build_pyramid(pts, 3, base, rf, None)
    P = pyr["points_list"]

    def check(got, q, s, r):
        counts = [(np.sqrt(((s.astype(np.float64) - x) ** 2).sum(1)) < r).sum() for x in q]
        assert got.shape[1] == max(1, max(counts))
        assert_same_neighbors(got, q, s, r, got.shape[1])

    for i in range(3):
        r = base * rf * 2**i
        check(pyr["neighbors_list"][i], P[i], P[i], r)
        if i < 2:
            check(pyr["subsampling_list"][i], P[i + 1], P[i], r)
            check(pyr["upsampling_list"][i], P[i], P[i + 1], 2 * r)


def test_build_pyramid_duplicates_and_tiny_clouds():
    base, rf = 0.05, 2.5
    dup = np.repeat(cloud(40, 9), 3, axis=0)  # every point three times: ties at distance 0
    for pts in (dup, cloud(1, 10), cloud(2, 11)):
        limits = [5, 4, 3, 2]
        pyr = build_pyramid(pts, 4, base, rf, limits)
        P = pyr["points_list"]
        assert_pyramid_lists(pyr, P, base, rf, limits)


def test_build_pyramid_with_a_dense_spot():
    """400 copies of one point: rows far longer than the average (sorted one by one)."""
    base, rf, limits = 0.05, 2.5, [20, 16, 12, 8]
    pts = np.vstack([cloud(1500, 15), np.repeat(cloud(1500, 15)[:1], 400, 0)])
    pyr = build_pyramid(pts, 4, base, rf, limits)
    P = pyr["points_list"]
    assert_pyramid_lists(pyr, P, base, rf, limits)


def test_build_pyramid_zero_limit_and_timings():
    pts = cloud(200, 12)
    timings = {}
    pyr = build_pyramid(pts, 3, 0.05, 2.5, [6, 0, 4], timings=timings)
    assert pyr["neighbors_list"][1].shape == (len(pyr["points_list"][1]), 0)
    assert pyr["upsampling_list"][0].shape == (len(pts), 0)
    r = 0.05 * 2.5
    P = pyr["points_list"]
    assert_same_neighbors(pyr["subsampling_list"][0], P[1], P[0], r, 6)
    assert {"grid_1", "neighbors_0", "upsampling_1", "subsampling_0"} <= set(timings)


def test_radius_neighbors_many_rows_without_limit():
    """More than 2**16 query rows: the two-digit radix grouping."""
    s = cloud(30, 13)
    rng = np.random.default_rng(14)
    q = (s[rng.integers(0, 30, 70000)] + rng.normal(0, 0.05, (70000, 3))).astype(np.float32)
    got = radius_neighbors(q, s, 0.1, None)
    d = np.sqrt(((q[:, None].astype(np.float64) - s[None].astype(np.float64)) ** 2).sum(-1))
    d = np.where(d < 0.1, d, np.inf)
    want_d = np.sort(d, 1)[:, : got.shape[1]]
    sp = np.vstack([s.astype(np.float64), np.full((1, 3), np.inf)])
    got_d = np.sqrt(((sp[got] - q[:, None].astype(np.float64)) ** 2).sum(-1))
    got_d = np.where(got == len(s), np.inf, got_d)
    assert got.shape[1] == int(np.isfinite(d).sum(1).max())
    np.testing.assert_allclose(got_d, want_d, atol=1e-9)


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


def test_bench_reference_pyramid_gives_the_same_lists():
    """The scipy-only reference the data bench times build_pyramid against."""
    from oca_bench.bench.data import reference_pyramid

    pts = cloud(500, 17)
    base, rf, limits = 0.05, 2.5, [12, 10, 8, 6]
    new, timings = build_pyramid(pts, 4, base, rf, limits), {}
    ref = reference_pyramid(pts, 4, base, rf, limits, timings=timings)
    P = new["points_list"]
    for a, b in zip(P, ref["points_list"]):
        np.testing.assert_array_equal(a, b)
    assert_pyramid_lists(ref, P, base, rf, limits)
    assert "upsampling_0" in timings
