"""Pinhole geometry, rigid transforms, rotations and PnP-RANSAC.

Conventions (docs/design.md "Conventions"): ``T_a_b`` maps coordinates in frame b to frame a;
pixels are ``(u, v) = (column, row)`` as in OpenCV; depth in metres with 0 = invalid.
All functions take and return numpy arrays (float64 unless stated).
"""

from __future__ import annotations

import cv2
import numpy as np

# ----------------------------------------------------------------------------- transforms


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4) rigid transform."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform, without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, atol: float = 1e-3) -> bool:
    """True when T is finite, its rotation orthonormal with det +1 and its last row [0 0 0 1]."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )


# ----------------------------------------------------------------------------- rotations


def quat_to_R(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion ``(qx, qy, qz, qw)`` (normalised here; ValueError if zero) -> (3, 3) rotation."""
    from scipy.spatial.transform import Rotation  # scipy.spatial: 0.3-0.6 s, only when used

    return Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion ``(qx, qy, qz, qw)`` with qw >= 0."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True)


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation of ``(x, y, z, w)`` quaternions along the shorter arc, alpha in
    [0, 1]; the result has the sign of ``q0``'s hemisphere."""
    from scipy.spatial.transform import Rotation, Slerp

    q0 = np.asarray(q0, dtype=np.float64)
    q = Slerp([0.0, 1.0], Rotation.from_quat([q0, q1]))(float(alpha)).as_quat()
    return q if q @ q0 >= 0 else -q


def axis_angle_to_R(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' formula."""
    R, _ = cv2.Rodrigues(
        np.asarray(axis, dtype=np.float64).reshape(3) / np.linalg.norm(axis) * angle_rad
    )
    return R


# ----------------------------------------------------------------------------- pinhole


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels (u, v); points behind the camera give inf."""
    z = points_cam[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points_cam[:, :2] / z) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    uv[(z[:, 0] <= 0)] = np.inf
    return uv


def back_project(depth_m: np.ndarray, K: np.ndarray, return_pixels: bool = False):
    """(H, W) depth -> (P, 3) camera-frame points for the valid (> 0) pixels.

    With ``return_pixels`` also returns the (P, 2) int pixels (u, v) they came from.
    """
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    points = np.stack([x, y, z], axis=1)
    if return_pixels:
        return points, np.stack([u, v], axis=1)
    return points


def back_project_pixels(uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) int pixels (u, v) -> (N, 3) camera points using the depth there (0 where invalid)."""
    u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
    z = depth_m[v, u].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


# ----------------------------------------------------------------------------- errors


def rre_deg(R_gt: np.ndarray, R_est: np.ndarray) -> float:
    """Relative rotation error in degrees: arccos((trace(R_est^T R_gt) - 1) / 2)."""
    c = (np.trace(R_est.T @ R_gt) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rte_m(t_gt: np.ndarray, t_est: np.ndarray) -> float:
    """Relative translation error in metres: ||t_gt - t_est||."""
    return float(np.linalg.norm(np.asarray(t_gt) - np.asarray(t_est)))


# ----------------------------------------------------------------------------- PnP


#: ``method=`` values of :func:`pnp_ransac`: the USAC variants' (score, sampler, local optimisation)
PNP_USAC_METHODS: dict[str, tuple[int, int, int]] = {
    "usac": (cv2.SCORE_METHOD_MSAC, cv2.SAMPLING_UNIFORM, cv2.LOCAL_OPTIM_NULL),
    "usac_lo": (cv2.SCORE_METHOD_MSAC, cv2.SAMPLING_UNIFORM, cv2.LOCAL_OPTIM_INNER_LO),
    "magsac": (cv2.SCORE_METHOD_MAGSAC, cv2.SAMPLING_UNIFORM, cv2.LOCAL_OPTIM_SIGMA),
    "prosac": (cv2.SCORE_METHOD_MSAC, cv2.SAMPLING_PROSAC, cv2.LOCAL_OPTIM_NULL),
}
PNP_METHODS = ("ransac", *PNP_USAC_METHODS)


def reprojection_errors(points_cloud: np.ndarray, uv: np.ndarray, K: np.ndarray, T: np.ndarray):
    """(N,) pixel distances between ``uv`` and the projections of ``points_cloud`` under
    ``T_cam_cloud``; inf for points behind the camera."""
    err = np.linalg.norm(project(transform(T, points_cloud), K) - uv, axis=1)
    return np.where(np.isfinite(err), err, np.inf)


def _refine_lm(points_cloud, uv, K, T, threshold_px: float, rounds: int = 2) -> np.ndarray:
    """Levenberg-Marquardt on the inliers of T (error < threshold_px), re-selecting them after
    each round; a round is kept only when its truncated squared error (MSAC cost over all
    correspondences) does not grow, so refinement never makes the estimate worse by that
    cost."""

    def cost(T_):
        e = reprojection_errors(points_cloud, uv, K, T_)
        return float(np.minimum(e, threshold_px) ** 2 @ np.ones(len(e))), e < threshold_px

    best, (best_cost, inl) = T, cost(T)
    for _ in range(rounds):
        if inl.sum() < 4:
            break
        rvec, _ = cv2.Rodrigues(best[:3, :3])
        tvec = best[:3, 3].reshape(3, 1).copy()
        try:
            rvec, tvec = cv2.solvePnPRefineLM(
                points_cloud[inl], uv[inl], K, np.zeros(4), rvec, tvec.astype(np.float64)
            )
        except cv2.error:
            break
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            break
        T_new = make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        c_new, inl_new = cost(T_new)
        if c_new > best_cost:
            break
        converged = np.array_equal(inl_new, inl)
        best, best_cost, inl = T_new, c_new, inl_new
        if converged:
            break
    return best


def pnp_ransac(
    points_cloud: np.ndarray,
    uv: np.ndarray,
    K: np.ndarray,
    iterations: int = 50000,
    reprojection_px: float = 8.0,
    confidence: float = 0.99,
    seed: int | None = 0,
    method: str = "ransac",
    scores: np.ndarray | None = None,
    refine: bool = False,
) -> np.ndarray | None:
    """Estimate ``T_cam_cloud`` from 2D-3D correspondences with a robust P3P estimator.

    Methods (``method=``). Numbers: ``python -m oca_bench.bench pnp`` at scale=cpu's settings
    (4 px threshold, 5000 iterations, confidence 0.99), each method on the same pairs,
    interleaved, on a shared 2-core CPU (absolute times noisy, ratios not): "synthetic" =
    120x160 image, f = 146 px, 96 correspondences, 1.5 px inlier noise, uniform outliers, 200
    trials per inlier ratio, success = RMSE over the inliers' points < 0.1 m; "real" = the 234 +
    234 test pairs of a trained cpu-scale Matr+Ref (zero_shot run; source = seven_scenes-like,
    eval RR 0.40, IR 0.18; target = scannet-like, RR 0.11, IR 0.11; 200-270 correspondences),
    success = the evaluation's RR (RMSE over the whole cloud < 0.1 m), RR of USAC methods as
    the mean over 5 seeds. Times are medians per call; "x" = vs ``"ransac"``:

    ============  =====================================  =====================================
    method        synthetic ratio 0.05 / 0.1 / 0.2 / 0.4   real source / target
    ============  =====================================  =====================================
    ransac        59 / 57 / 43 / 3.5 ms;                 38 / 62 ms; RR 0.402 / 0.111
                  success 0.025 / 0.81 / 1 / 1
    ransac+lm     x1.0-1.1; 0.015 / 0.82 / 1 / 1         x1.0; RR 0.427 / 0.132 (+6/-0, +6/-1)
    usac          x0.26 / 0.26 / 0.09 / 0.37;            x0.11 / 0.08; RR 0.456 / 0.136
                  0.03 / 0.945 / 1 / 1
    usac+lm       x0.27 / 0.27 / 0.09 / 0.45;            x0.12 / 0.09 (mean x0.11 / 0.10);
                  0.03 / 0.945 / 1 / 1                   RR 0.448 / 0.135
    usac_lo       x0.28 / 0.27 / 0.11 / 0.82; 0.95 @0.1  x0.24 / 0.16; RR 0.452 / 0.150
    magsac        x0.30 / 0.28 / 0.13 / 0.82; 0.905 @0.1 x0.29 / 0.20; RR 0.444 / 0.138
    prosac+lm     x0.28 / 0.27 / 0.10 / 0.50; 0.735 @0.1 x0.14 / 0.10; RR 0.41 / 0.11 (1 seed)
    usac+lm@1000  x0.07 / 0.07 / 0.09 / 0.45; 0.545 @0.1 x0.12 / 0.08; RR 0.446 / 0.132
    ============  =====================================  =====================================

    - ``"ransac"`` (default, the behaviour of every config): OpenCV's classic
      ``solvePnPRansac(flags=SOLVEPNP_P3P)``: 4-point P3P samples (the 4th point picks one of
      P3P's solutions), RANSAC inlier count, EPnP on the inliers. Its iteration count adapts to
      the confidence, but for a 4-point sample: on synthetic pairs it exits early only at
      inlier ratios >= ~0.3 and runs all 5000 iterations at <= 0.2 (~11 us an iteration at 96
      correspondences); on real pairs 2/3 of the source and 1/3 of the target pairs stop
      before 2500. OpenCV reseeds this RANSAC's RNG itself on every call: ``seed`` has no
      effect on it (``cv2.setRNGSeed`` is still called), the result is deterministic anyway.
    - ``"usac"``: OpenCV's USAC framework (``cv2.UsacParams``): 3-point P3P samples (each of
      P3P's up to 4 solutions scored), MSAC score, no local optimisation, a final
      least-squares polish on the inliers. Fewer iterations for the same confidence (a 3-point
      sample) at ~3 us an iteration.
    - ``"usac_lo"``: ``"usac"`` plus USAC's inner local optimisation of every new best model.
    - ``"magsac"``: MAGSAC++ score with sigma-consensus local optimisation.
    - ``"prosac"``: ``"usac"`` with the PROSAC sampler: correspondences are tried in order of
      ``scores`` (required; higher = more likely an inlier, e.g. the skeleton's
      ``out["corr_scores"]``). The skeleton's scores separate inliers weakly (AUC ~0.6), and
      then PROSAC loses to uniform sampling (synthetic ratio 0.1: 0.735 vs 0.945).
    - ``refine=True`` ("+lm" above): Levenberg-Marquardt on the inliers, ~0.3 ms; it halves
      the synthetic pose RMSE of ``"ransac"`` / ``"usac"`` and gains a few real pairs.

    USAC runs single-threaded and is seeded through ``UsacParams.randomGeneratorState``: the
    same ``seed`` gives the same pose (another seed moves ~1 in 10 real pairs across the RR
    threshold, both ways; RR over 5 seeds: sd 0.01).

    Args:
        points_cloud: (N, 3) points in the cloud frame.
        uv: (N, 2) pixels (u, v) of the same correspondences.
        K: (3, 3) intrinsics.
        iterations: the most RANSAC iterations (every method stops earlier once ``confidence``
            is reached).
        reprojection_px: inlier threshold, pixels.
        seed: RNG seed (None: ``"ransac"`` as with any seed, USAC a fresh random seed).
        method: one of :data:`PNP_METHODS`.
        scores: (N,) per-correspondence scores, only used (and required) by ``"prosac"``.
        refine: after the robust estimate, Levenberg-Marquardt on its inliers
            (``cv2.solvePnPRefineLM``, inliers re-selected, at most 2 rounds, a round kept only
            if it does not raise the truncated reprojection cost).
    Returns:
        (4, 4) T_cam_cloud, or None with fewer than 4 correspondences (or mismatched inputs) or
        when the estimator finds no model. Like the default, every method returns some pose
        for all-outlier input (fitted to a few chance inliers); it does not register.
    """
    if method not in PNP_METHODS:
        raise ValueError(f"pnp_ransac: unknown method {method!r}; expected one of {PNP_METHODS}")
    points_cloud = np.ascontiguousarray(points_cloud, dtype=np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    if len(points_cloud) < 4 or len(points_cloud) != len(uv):
        return None
    if method == "ransac":
        T = _pnp_opencv_ransac(points_cloud, uv, K, iterations, reprojection_px, confidence, seed)
    else:
        if method == "prosac":
            if scores is None:
                raise ValueError("pnp_ransac: method='prosac' needs scores")
            scores = np.asarray(scores, dtype=np.float64).reshape(-1)
            if len(scores) != len(uv):
                raise ValueError(f"pnp_ransac: {len(scores)} scores for {len(uv)} correspondences")
            order = np.argsort(-scores, kind="stable")
            points_cloud, uv = points_cloud[order], uv[order]
        T = _pnp_usac(
            points_cloud,
            uv,
            K,
            PNP_USAC_METHODS[method],
            iterations,
            reprojection_px,
            confidence,
            seed,
        )
    if T is not None and refine:
        T = _refine_lm(points_cloud, uv, K, T, float(reprojection_px))
    return T


def _pnp_opencv_ransac(points_cloud, uv, K, iterations, reprojection_px, confidence, seed):
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    try:
        ok, rvec, tvec, _ = cv2.solvePnPRansac(
            points_cloud,
            uv,
            K,
            np.zeros(4),
            iterationsCount=int(iterations),
            reprojectionError=float(reprojection_px),
            confidence=float(confidence),
            flags=cv2.SOLVEPNP_P3P,
        )
    except cv2.error:
        return None
    return _pose_or_none(ok, rvec, tvec)


def _pnp_usac(points_cloud, uv, K, kind, iterations, reprojection_px, confidence, seed):
    score, sampler, lo = kind
    params = cv2.UsacParams()
    params.threshold = float(reprojection_px)
    params.maxIterations = int(iterations)
    params.confidence = float(confidence)
    params.score = score
    params.sampler = sampler
    params.loMethod = lo
    params.final_polisher = cv2.LSQ_POLISHER
    params.isParallel = False
    if seed is None:
        seed = int(np.random.default_rng().integers(2**31))
    params.randomGeneratorState = int(seed) % (2**31)
    try:
        ok, _, rvec, tvec, _ = cv2.solvePnPRansac(points_cloud, uv, K, np.zeros(4), params=params)
    except cv2.error:
        return None
    return _pose_or_none(ok, rvec, tvec)


def _pose_or_none(ok, rvec, tvec) -> np.ndarray | None:
    if not ok or rvec is None or tvec is None:
        return None
    if not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return None
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    return make_T(R, np.asarray(tvec, dtype=np.float64).reshape(3))
