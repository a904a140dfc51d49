"""Registration metrics of 2D3D-MATR's eval.py (docs/reference.md M4), per pair and aggregated.

Per pair (``pair_metrics``):
- IR  inlier ratio: fraction of the predicted pixel-point correspondences with
      ||T_gt p - q|| < 0.05 m, q = the pixel back-projected with its depth; pixels without depth
      count as outliers; 0 correspondences -> IR = 0.
- FMR feature matching recall of a pair: 1 when IR >= 0.1.
- PIR patch inlier ratio: |predicted node pairs that are GT node pairs (both overlaps > 0)| /
      |predicted node pairs| (0 when nothing is predicted).
- RR  registration recall of a pair: 1 when RMSE < 0.1 m, RMSE over all points of the input
      cloud between T_gt p and T_est p; a failed estimate (None, < 4 correspondences) -> 0.
- RRE (deg) / RTE (m) only for registered pairs (NaN otherwise).

``aggregate(records)``: each metric averaged over the pairs of a scene, then over the scenes
(macro average); RRE/RTE averaged over the registered pairs of a scene (scenes without any are
skipped); ``RRE_median``/``RTE_median`` = mean over scenes of the per-scene median. Per scene the
same keys are given as ``"<scene>/IR"`` etc., and ``"<scene>/num_pairs"``. Ratios are fractions
in [0, 1] (multiply by 100 for the paper's percentages).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from oca_bench.geometry import rre_deg, rte_m, transform

IR_THRESHOLD_M = 0.05
FMR_THRESHOLD = 0.1
RR_THRESHOLD_M = 0.1
METRIC_KEYS = ("IR", "FMR", "PIR", "RR", "RRE", "RTE")


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def inlier_mask(
    points_cloud, uv, depth_m, K, T_cam_cloud, threshold_m: float = IR_THRESHOLD_M
) -> np.ndarray:
    """(C,) bool: correspondence i is an inlier, ||T_cam_cloud p_i - q_i|| < threshold_m.

    ``points_cloud`` (C, 3) cloud frame, ``uv`` (C, 2) pixels (u, v), ``depth_m`` (H, W) metres;
    q_i is pixel i back-projected with its depth; pixels without depth (or outside the image)
    are outliers.
    """
    pts = _np(points_cloud).astype(np.float64).reshape(-1, 3)
    uv = _np(uv).reshape(-1, 2)
    if len(pts) != len(uv):
        raise ValueError(f"inlier_mask: {len(pts)} points but {len(uv)} pixels")
    if len(pts) == 0:
        return np.zeros(0, dtype=bool)
    depth = _np(depth_m).astype(np.float64)
    depth = depth.reshape(depth.shape[-2:])
    K = _np(K).astype(np.float64)
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    H, W = depth.shape
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = np.zeros(len(u))
    z[inside] = depth[v[inside], u[inside]]
    q = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    p = transform(_np(T_cam_cloud).astype(np.float64), pts)
    return (np.linalg.norm(p - q, axis=1) < threshold_m) & (z > 0)


def inlier_ratio(
    points_cloud, uv, depth_m, K, T_cam_cloud, threshold_m: float = IR_THRESHOLD_M
) -> float:
    """Fraction of correspondences (C, 3) cloud points <-> (C, 2) pixels (u, v) that are inliers
    (``inlier_mask``); 0 without correspondences."""
    mask = inlier_mask(points_cloud, uv, depth_m, K, T_cam_cloud, threshold_m)
    return float(mask.mean()) if len(mask) else 0.0


def rmse_m(points_cloud, T_gt, T_est) -> float:
    """sqrt(mean ||T_gt p - T_est p||^2) over the (N, 3) cloud points, metres."""
    pts = _np(points_cloud).astype(np.float64).reshape(-1, 3)
    if T_est is None:
        return math.inf
    d = transform(_np(T_gt).astype(np.float64), pts) - transform(_np(T_est).astype(np.float64), pts)
    return float(np.sqrt((d**2).sum(1).mean()))


def patch_inlier_ratio(pred_img, pred_pcd, gt_img, gt_pcd) -> float:
    """|{predicted node pairs} ∩ {GT node pairs}| / |{predicted node pairs}|."""
    pred_img, pred_pcd = _np(pred_img).astype(np.int64), _np(pred_pcd).astype(np.int64)
    if len(pred_img) == 0:
        return 0.0
    gt = set(zip(_np(gt_img).astype(np.int64).tolist(), _np(gt_pcd).astype(np.int64).tolist()))
    hits = sum((a, b) in gt for a, b in zip(pred_img.tolist(), pred_pcd.tolist()))
    return hits / len(pred_img)


def pair_metrics(
    points_cloud,
    corr_points,
    corr_uv,
    depth_m,
    K,
    T_gt,
    T_est,
    pred_node_img=None,
    pred_node_pcd=None,
    gt_node_img=None,
    gt_node_pcd=None,
    ir_threshold_m: float = IR_THRESHOLD_M,
    rr_threshold_m: float = RR_THRESHOLD_M,
    fmr_threshold: float = FMR_THRESHOLD,
) -> dict:
    """Metrics of one pair.

    Args:
        points_cloud: (N, 3) the whole input cloud (for the RMSE).
        corr_points / corr_uv: (C, 3) cloud points and (C, 2) pixels (u, v) of the predicted
            correspondences. depth_m (H, W), K (3, 3), T_gt (4, 4), T_est (4, 4) or None.
        pred_node_* / gt_node_*: predicted and GT coarse node pairs (for PIR; NaN if omitted).
    Returns {"IR", "FMR" (0/1), "PIR", "RR" (0/1), "RRE", "RTE" (NaN unless registered),
        "rmse" (inf if no estimate), "n_corr", "registered" (bool)}.
    """
    ir = inlier_ratio(corr_points, corr_uv, depth_m, K, T_gt, ir_threshold_m)
    rmse = rmse_m(points_cloud, T_gt, T_est)
    registered = bool(T_est is not None and rmse < rr_threshold_m)
    if pred_node_img is not None and gt_node_img is not None:
        pir = patch_inlier_ratio(pred_node_img, pred_node_pcd, gt_node_img, gt_node_pcd)
    else:
        pir = math.nan
    rre = rte = math.nan
    if registered:
        T_gt_np, T_est_np = _np(T_gt).astype(np.float64), _np(T_est).astype(np.float64)
        rre = rre_deg(T_gt_np[:3, :3], T_est_np[:3, :3])
        rte = rte_m(T_gt_np[:3, 3], T_est_np[:3, 3])
    return {
        "IR": ir,
        "FMR": float(ir >= fmr_threshold),
        "PIR": pir,
        "RR": float(registered),
        "RRE": rre,
        "RTE": rte,
        "rmse": rmse,
        "n_corr": int(len(_np(corr_uv).reshape(-1, 2))),
        "registered": registered,
    }


def _nanmean(values) -> float:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(vals)) if vals else math.nan


def aggregate(records: list[dict]) -> dict:
    """Macro average over scenes of the per-scene means (see the module docstring).

    Each record needs "scene" and the keys of ``pair_metrics``; "registered" defaults to RR.
    """
    by_scene: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        if "scene" not in r:
            raise KeyError(f"aggregate: record without 'scene': {r}")
        by_scene[str(r["scene"])].append(r)
    out: dict = {}
    per_scene: dict[str, dict] = {}
    for scene in sorted(by_scene):
        rs = by_scene[scene]
        reg = [r for r in rs if r.get("registered", r["RR"] >= 0.5)]
        s = {k: _nanmean(r[k] for r in rs) for k in ("IR", "FMR", "PIR", "RR")}
        s["RRE"] = _nanmean(r["RRE"] for r in reg)
        s["RTE"] = _nanmean(r["RTE"] for r in reg)
        s["RRE_median"] = float(np.median([r["RRE"] for r in reg])) if reg else math.nan
        s["RTE_median"] = float(np.median([r["RTE"] for r in reg])) if reg else math.nan
        s["num_pairs"] = len(rs)
        per_scene[scene] = s
        for k, v in s.items():
            out[f"{scene}/{k}"] = v
    for k in (*METRIC_KEYS, "RRE_median", "RTE_median"):
        out[k] = _nanmean(s[k] for s in per_scene.values())
    out["num_pairs"] = len(records)
    out["num_scenes"] = len(per_scene)
    return out
