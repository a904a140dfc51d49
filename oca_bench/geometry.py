"""Pinhole geometry, rigid transforms, rotations and PnP-RANSAC.

Conventions (DESIGN.md): ``T_a_b`` maps coordinates in frame b to frame a; pixels are
``(u, v) = (column, row)`` as in OpenCV; depth in metres with 0 = invalid.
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
    """Unit quaternion ``(qx, qy, qz, qw)`` (normalised here) -> (3, 3) rotation."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion ``(qx, qy, qz, qw)`` with qw >= 0."""
    m = np.asarray(R, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation of ``(x, y, z, w)`` quaternions, alpha in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=np.float64) / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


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


def pnp_ransac(
    points_cloud: np.ndarray,
    uv: np.ndarray,
    K: np.ndarray,
    iterations: int = 50000,
    reprojection_px: float = 8.0,
    confidence: float = 0.99,
    seed: int | None = 0,
) -> np.ndarray | None:
    """Estimate ``T_cam_cloud`` from 2D-3D correspondences with OpenCV's P3P RANSAC.

    Args:
        points_cloud: (N, 3) points in the cloud frame.
        uv: (N, 2) pixels (u, v) of the same correspondences.
        K: (3, 3) intrinsics.
    Returns:
        (4, 4) T_cam_cloud, or None with fewer than 4 correspondences or when RANSAC fails.
    """
    points_cloud = np.ascontiguousarray(points_cloud, dtype=np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(points_cloud) < 4 or len(points_cloud) != len(uv):
        return None
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    try:
        ok, rvec, tvec, _ = cv2.solvePnPRansac(
            points_cloud,
            uv,
            np.asarray(K, dtype=np.float64),
            np.zeros(4),
            iterationsCount=int(iterations),
            reprojectionError=float(reprojection_px),
            confidence=float(confidence),
            flags=cv2.SOLVEPNP_P3P,
        )
    except cv2.error:
        return None
    if not ok or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return None
    R, _ = cv2.Rodrigues(rvec)
    return make_T(R, tvec.reshape(3))
