"""LDF-I2P (proxy): 2D3D-MATR + a keypoint-learning head on the fine features.

**This is NOT the published LDF-I2P** (Peng, An, Yang, Liu, IEEE TIM 74, 2025). No code, paper
text or abstract of it was available (`docs/reference.md` B4); OCA only says it is a
prior-free, keypoint-based correspondence-learning method with transformer cross-attention.
Every table, config and log labels it "LDF-I2P (proxy)". The proxy follows the keypoint branch
of the same group's public MinCD-PnP demo (`anpei96/mincd-pnp-demo`), which is a guess:

- 2D keypoints: Shi-Tomasi corners of the grey image (OpenCV goodFeaturesToTrack; at most 4096,
  quality 0.001, min distance 1 px).
- 3D keypoint score of each fine point p: s_p = max_q exp(-alpha ||f_q - f_p||) over the corners q,
  on L2-normalised fine features (alpha = 1); the "head" has no weights of its own, it shapes
  the fine features.
- Keypoint labels: m_r(p) = 1 when p, moved into the camera by the GT and projected, lands within
  r px of a corner (r = 1 and 3), is in front of the camera and inside the image, and (guess,
  ``visibility_tol_m``) agrees with the depth map there within 3.75 cm (occluded points are 0).
- L_key = mean (s - m_1)^2 + mean (s - m_3)^2, weight ``key_weight`` = 0.2.
- Keypoint circle loss (weight ``circle_weight`` = 0.16): features of corners with valid depth vs
  features of detected 3D keypoints (s >= 0.35, used only when at least ``min_detected`` are
  detected; MinCD uses 1000, which a 4096-point CPU cloud rarely reaches, so the config may lower
  it); positive when the back-projected corner and the GT-aligned point are < 3.75 cm apart,
  negative when > 10 cm; squared feature distance, scale 24, margins 0.1 / 1.4 (MATR's fine loss);
  at most ``max_pairs`` (256) of each side, sampled at random.
- Schedule ``two_stage``: stage 1 is Matr's own pretraining stage (shared), stage 2 loads it and
  adds the keypoint losses for ceil(E1 / 2) epochs (MinCD: 20 + 20).

Not built: MinCD's optional test-time restriction of fine matching to points with s >= 0.35.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from oca_bench.geometry import back_project_pixels, project, transform
from oca_bench.models.baselines.base import BaselineAdapter, register_adapter
from oca_bench.models.losses import circle_loss
from oca_bench.util.determinism import randperm

LUMA = (0.2125, 0.7154, 0.0721)


def shi_tomasi_corners(
    image: torch.Tensor, max_corners: int = 4096, quality: float = 0.001, min_distance: float = 1.0
) -> np.ndarray:
    """(1, 3, H, W) or (3, H, W) RGB in [0, 1] -> (K, 2) int64 corner pixels (u, v)."""
    img = image.detach().cpu().float()
    img = img[0] if img.dim() == 4 else img
    if img.dim() != 3 or img.shape[0] not in (1, 3):
        raise ValueError(
            f"shi_tomasi_corners: image must be (3, H, W) RGB, got {tuple(image.shape)}"
        )
    grey = img[0] if img.shape[0] == 1 else sum(w * img[i] for i, w in enumerate(LUMA))
    pts = cv2.goodFeaturesToTrack(
        np.ascontiguousarray(grey.numpy(), dtype=np.float32), max_corners, quality, min_distance
    )
    if pts is None:
        return np.zeros((0, 2), dtype=np.int64)
    return np.rint(pts.reshape(-1, 2)).astype(np.int64)


def keypoint_labels(
    points: np.ndarray,
    T_cam_cloud: np.ndarray,
    K: np.ndarray,
    corners_uv: np.ndarray,
    image_hw: tuple[int, int],
    radii_px: tuple[float, ...] = (1.0, 3.0),
    depth_m: np.ndarray | None = None,
    visibility_tol_m: float | None = 0.0375,
) -> np.ndarray:
    """(N, 3) cloud points -> (N, len(radii_px)) float32 labels in {0, 1} (see module docstring)."""
    n = points.shape[0]
    labels = np.zeros((n, len(radii_px)), dtype=np.float32)
    if n == 0 or len(corners_uv) == 0:
        return labels
    cam = transform(np.asarray(T_cam_cloud, dtype=np.float64), points.astype(np.float64))
    uv = project(cam, np.asarray(K, dtype=np.float64))
    h, w = image_hw
    ok = np.isfinite(uv).all(1) & (uv[:, 0] > -0.5) & (uv[:, 1] > -0.5)
    ok &= (uv[:, 0] < w - 0.5) & (uv[:, 1] < h - 0.5)
    if depth_m is not None and visibility_tol_m is not None:
        pix = np.rint(np.where(ok[:, None], uv, 0)).astype(np.int64)
        d = depth_m[pix[:, 1], pix[:, 0]]
        ok &= (d > 0) & (np.abs(d - cam[:, 2]) < visibility_tol_m)
    dist, _ = cKDTree(corners_uv.astype(np.float64)).query(np.where(ok[:, None], uv, 0.0))
    for j, r in enumerate(radii_px):
        labels[:, j] = (ok & (dist <= r)).astype(np.float32)
    return labels


def keypoint_scores(
    pcd_f_norm: torch.Tensor, kp_f_norm: torch.Tensor, alpha: float = 1.0, chunk: int = 8192
) -> torch.Tensor:
    """(N, C), (K, C) unit features -> (N,) s_p = max_q exp(-alpha ||f_q - f_p||).

    For unit features ||f_q - f_p||^2 = 2 - 2 f_q . f_p, so the nearest corner is the one of
    largest dot product. It is found without autograd over the (N, K) products (in ``chunk``
    rows); then the distance to it is recomputed with autograd. The gradient is the minimum's
    own, which reaches only the nearest corner (on an exact tie the first one, where
    ``amin``'s backward would split it), without the (N, K) matrices autograd would keep.
    """
    with torch.no_grad():
        nearest = torch.cat(
            [(part @ kp_f_norm.t()).argmax(dim=1) for part in torch.split(pcd_f_norm, chunk)]
        )
    dot = (pcd_f_norm * kp_f_norm[nearest]).sum(dim=1)
    return torch.exp(-alpha * torch.sqrt(torch.clamp(2.0 - 2.0 * dot, min=0.0) + 1e-12))


@register_adapter
class LDFI2PProxyAdapter(BaselineAdapter):
    """LDF-I2P (proxy): Matr + MinCD-style keypoint losses on the fine features (two-stage)."""

    name = "ldf_i2p"
    label = "LDF-I2P (proxy)"
    schedule = "two_stage"
    note = "no public description exists; a documented keypoint-head proxy."

    def __init__(
        self,
        key_weight: float = 0.2,
        circle_weight: float = 0.16,
        alpha: float = 1.0,
        max_corners: int = 4096,
        corner_quality: float = 0.001,
        corner_min_distance: float = 1.0,
        radii_px: tuple[float, ...] | list[float] = (1.0, 3.0),
        visibility_tol_m: float | None = 0.0375,
        detect_threshold: float = 0.35,
        min_detected: int = 1000,
        pos_radius_m: float = 0.0375,
        neg_radius_m: float = 0.1,
        max_pairs: int = 256,
        log_scale: float = 24.0,
        **dims,
    ) -> None:
        super().__init__(**dims)
        self.key_weight, self.circle_weight, self.alpha = key_weight, circle_weight, alpha
        self.max_corners, self.corner_quality = int(max_corners), float(corner_quality)
        self.corner_min_distance = float(corner_min_distance)
        self.radii_px, self.visibility_tol_m = tuple(radii_px), visibility_tol_m
        self.detect_threshold, self.min_detected = float(detect_threshold), int(min_detected)
        self.pos_radius_m, self.neg_radius_m = float(pos_radius_m), float(neg_radius_m)
        self.max_pairs, self.log_scale = int(max_pairs), float(log_scale)

    def extra_losses(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        img_f, pcd_f = out["img_feats_f"], out["pcd_feats_f"]  # (1, C, H, W), (N, C)
        h, w = img_f.shape[-2:]
        if tuple(batch["image"].shape[-2:]) != (h, w):
            raise ValueError(
                f"LDF-I2P (proxy): fine image features {h}x{w} differ from the image "
                f"{tuple(batch['image'].shape[-2:])}"
            )
        corners = shi_tomasi_corners(
            batch["image"], self.max_corners, self.corner_quality, self.corner_min_distance
        )
        zero = pcd_f.sum() * 0.0
        if len(corners) == 0:
            return {"ldf/key": zero, "ldf/kp_circle": zero}
        uv_t = torch.as_tensor(corners, device=img_f.device)
        kp_f = F.normalize(img_f[0][:, uv_t[:, 1], uv_t[:, 0]].t(), dim=1)  # (K, C)
        pcd_n = F.normalize(pcd_f, dim=1)
        scores = keypoint_scores(pcd_n, kp_f, self.alpha)  # (N,)
        points = out["points_f"].detach().cpu().double().numpy()
        T = batch["T_cam_cloud"].detach().cpu().double().numpy()
        K = batch["K"].detach().cpu().double().numpy()
        depth = batch["depth_m"].detach().cpu().float().numpy().reshape(h, w)
        labels = keypoint_labels(
            points, T, K, corners, (h, w), self.radii_px, depth, self.visibility_tol_m
        )
        lab = torch.as_tensor(labels, device=scores.device, dtype=scores.dtype)
        key = sum(((scores - lab[:, j]) ** 2).mean() for j in range(lab.shape[1]))
        losses = {"ldf/key": self.key_weight * key, "ldf/kp_circle": zero}
        detected = torch.nonzero(scores.detach() >= self.detect_threshold, as_tuple=True)[0]
        kp_xyz = back_project_pixels(corners, depth, K)  # (K, 3) camera frame, 0 = no depth
        has_depth = np.nonzero(kp_xyz[:, 2] > 0)[0]
        if detected.numel() < max(self.min_detected, 1) or len(has_depth) == 0:
            return losses
        gen = out.get("generator")
        sel3 = detected[randperm(detected.numel(), detected.device, gen)[: self.max_pairs]]
        sel2 = torch.as_tensor(has_depth)[randperm(len(has_depth), None, gen)[: self.max_pairs]]
        p_cam = transform(T, points[sel3.cpu().numpy()])
        geo = np.linalg.norm(kp_xyz[sel2.numpy()][:, None] - p_cam[None], axis=-1)  # (K', N')
        geo = torch.as_tensor(geo, device=scores.device, dtype=scores.dtype)
        f2, f3 = kp_f[sel2.to(kp_f.device)], pcd_n[sel3]
        feat_d = torch.clamp(2.0 - 2.0 * f2 @ f3.t(), min=0.0)  # squared distance (K', N')
        pos, neg = geo < self.pos_radius_m, geo > self.neg_radius_m
        if pos.any():
            losses["ldf/kp_circle"] = self.circle_weight * circle_loss(
                feat_d, pos, neg, log_scale=self.log_scale
            )
        return losses
