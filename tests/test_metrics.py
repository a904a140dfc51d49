"""Registration metrics on known poses, the macro average, and PnP with 50% outliers."""

import math

import numpy as np
import pytest

from oca_bench import geometry, metrics


def _scene(seed=0, n=500):
    rng = np.random.default_rng(seed)
    K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
    T = geometry.make_T(geometry.axis_angle_to_R([0.2, 1.0, -0.3], 0.4), [0.1, -0.2, 0.3])
    pts_cam = np.column_stack(
        [rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(1.5, 3.5, n)]
    )
    cloud = geometry.transform(geometry.invert_T(T), pts_cam)
    return K, T, cloud, pts_cam


def test_gt_pose_registers_and_rotation_error_is_known():
    K, T, cloud, _ = _scene()
    assert metrics.rmse_m(cloud, T, T) == pytest.approx(0.0, abs=1e-12)
    for deg in (1.0, 5.0, 30.0):
        dR = geometry.axis_angle_to_R([0.3, -0.5, 0.8], np.deg2rad(deg))
        T_est = T.copy()
        T_est[:3, :3] = dR @ T[:3, :3]
        rec = metrics.pair_metrics(cloud, cloud[:0], np.zeros((0, 2)), np.ones((4, 4)), K, T, T_est)
        rmse = metrics.rmse_m(cloud, T, T_est)
        assert rec["RR"] == float(rmse < 0.1)
        if rec["registered"]:
            assert rec["RRE"] == pytest.approx(deg, abs=1e-6)
            assert rec["RTE"] == pytest.approx(0.0, abs=1e-9)
    rec = metrics.pair_metrics(cloud, cloud[:0], np.zeros((0, 2)), np.ones((4, 4)), K, T, T)
    assert rec["RR"] == 1.0 and rec["RRE"] == pytest.approx(0, abs=1e-5) and rec["IR"] == 0.0
    rec = metrics.pair_metrics(cloud, cloud[:0], np.zeros((0, 2)), np.ones((4, 4)), K, T, None)
    assert rec["RR"] == 0.0 and math.isnan(rec["RRE"]) and rec["rmse"] == math.inf
    T_far = T.copy()
    T_far[:3, 3] += [0.3, 0, 0]
    assert (
        metrics.pair_metrics(cloud, cloud[:0], np.zeros((0, 2)), np.ones((4, 4)), K, T, T_far)["RR"]
        == 0.0
    )


def test_rmse_literal():
    K, T, cloud, _ = _scene(n=50)
    T2 = T.copy()
    T2[:3, 3] += [0.03, 0.04, 0.0]  # every point moves 5 cm
    assert metrics.rmse_m(cloud, T, T2) == pytest.approx(0.05)


def test_inlier_ratio_counts_missing_depth_as_outlier():
    K = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    depth = np.full((10, 10), 2.0)
    depth[0, 0] = 0.0
    uv = np.array([[3, 4], [7, 1], [0, 0], [5, 5]])
    z = depth[uv[:, 1], uv[:, 0]]
    pts = np.stack([(uv[:, 0] - 4.5) * z / 10, (uv[:, 1] - 4.5) * z / 10, z], 1)
    pts[3, 2] += 0.06  # 6 cm off: outlier
    pts[1, 0] += 0.04  # 4 cm off: inlier
    mask = metrics.inlier_mask(pts, uv, depth, K, np.eye(4))
    assert mask.tolist() == [True, True, False, False]
    assert metrics.inlier_ratio(pts, uv, depth, K, np.eye(4)) == 0.5
    assert metrics.inlier_ratio(pts[:0], uv[:0], depth, K, np.eye(4)) == 0.0
    with pytest.raises(ValueError, match="points but"):
        metrics.inlier_ratio(pts, uv[:2], depth, K, np.eye(4))


def test_pir_and_fmr():
    assert metrics.patch_inlier_ratio([1, 2, 3, 4], [0, 0, 1, 1], [1, 3, 9], [0, 1, 9]) == 0.5
    assert metrics.patch_inlier_ratio([], [], [1], [1]) == 0.0


def test_aggregate_is_macro_over_scenes():
    def rec(scene, ir, rr, rre=1.0):
        return {
            "scene": scene,
            "IR": ir,
            "FMR": float(ir >= 0.1),
            "PIR": ir,
            "RR": rr,
            "RRE": rre if rr else math.nan,
            "RTE": 0.01 if rr else math.nan,
            "registered": bool(rr),
        }

    recs = [rec("a", 0.5, 1, 2.0), rec("a", 0.05, 0), rec("a", 0.3, 1, 4.0), rec("b", 0.2, 0)]
    agg = metrics.aggregate(recs)
    assert agg["a/IR"] == pytest.approx((0.5 + 0.05 + 0.3) / 3)
    assert agg["a/RR"] == pytest.approx(2 / 3) and agg["b/RR"] == 0.0
    assert agg["IR"] == pytest.approx((agg["a/IR"] + 0.2) / 2)  # not the pair mean
    assert agg["RR"] == pytest.approx(1 / 3)
    assert agg["FMR"] == pytest.approx((2 / 3 + 1) / 2)
    assert agg["a/RRE"] == pytest.approx(3.0) and math.isnan(agg["b/RRE"])
    assert agg["RRE"] == pytest.approx(3.0)  # scenes without registered pairs are skipped
    assert agg["a/num_pairs"] == 3 and agg["num_scenes"] == 2
    for k in ("IR", "RR", "RRE", "RTE", "PIR", "FMR"):
        assert k in agg and f"a/{k}" in agg


def test_pnp_recovers_pose_with_half_outliers():
    K, T, cloud, pts_cam = _scene(seed=1, n=200)
    uv = geometry.project(pts_cam, K)
    rng = np.random.default_rng(5)
    bad = rng.choice(200, 100, replace=False)
    uv[bad] = rng.uniform([0, 0], [160, 120], size=(100, 2))
    T_est = geometry.pnp_ransac(cloud, uv, K, iterations=2000, reprojection_px=2.0)
    assert T_est is not None
    assert geometry.rre_deg(T[:3, :3], T_est[:3, :3]) < 0.5
    assert geometry.rte_m(T[:3, 3], T_est[:3, 3]) < 0.01
    assert metrics.rmse_m(cloud, T, T_est) < 0.01
    assert geometry.pnp_ransac(cloud[:3], uv[:3], K) is None
