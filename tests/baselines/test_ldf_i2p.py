"""LDF-I2P (proxy): corners, keypoint labels, keypoint scores and the proxy losses."""

import numpy as np
import pytest
import torch

from oca_bench.models.baselines import build_adapter
from oca_bench.models.baselines.ldf_i2p import (
    LDFI2PProxyAdapter,
    keypoint_labels,
    keypoint_scores,
    shi_tomasi_corners,
)
from oca_bench.models.losses import circle_loss

K = np.array([[100.0, 0, 20.0], [0, 100.0, 16.0], [0, 0, 1]])


def _squares_image(h=32, w=40):
    img = np.zeros((3, h, w), dtype=np.float32)
    img[:, 8:20, 10:26] = (
        1.0  # a white rectangle: corners near (10, 8), (25, 8), (10, 19), (25, 19)
    )
    return torch.from_numpy(img)


def test_corners_find_the_rectangle():
    corners = shi_tomasi_corners(_squares_image()[None])
    assert corners.dtype == np.int64 and corners.shape[1] == 2
    for u, v in [(10, 8), (25, 8), (10, 19), (25, 19)]:
        assert np.abs(corners - [u, v]).max(axis=1).min() <= 2, (u, v)
    flat = shi_tomasi_corners(torch.full((3, 32, 40), 0.5))
    assert flat.shape == (0, 2)
    with pytest.raises(ValueError, match="RGB"):
        shi_tomasi_corners(torch.zeros(2, 8, 8))


def test_keypoint_labels_literal():
    corners = np.array([[5, 5], [30, 20]])
    # camera-frame points (T = identity) placed to project at chosen pixels, depth 2 m
    pix = np.array([[5.0, 5.0], [6.5, 5.0], [32.0, 22.0], [33.5, 20.0], [5.0, 5.0], [50.0, 5.0]])
    z = np.array([2.0, 2.0, 2.0, 2.0, -2.0, 2.0])
    pts = np.stack([(pix[:, 0] - 20) * np.abs(z) / 100, (pix[:, 1] - 16) * np.abs(z) / 100, z], 1)
    T = np.eye(4)
    lab = keypoint_labels(pts, T, K, corners, (32, 40), (1.0, 3.0), None, None)
    # distances to nearest corner: 0, 1.5, sqrt(8)=2.83, 3.5; point 4 is behind, point 5 outside
    expected = np.array([[1, 1], [0, 1], [0, 1], [0, 0], [0, 0], [0, 0]], dtype=np.float32)
    np.testing.assert_array_equal(lab, expected)
    # an occluder in the depth map hides point 0 (depth 1 m there vs its 2 m)
    depth = np.full((32, 40), 2.0, dtype=np.float32)
    depth[5, 5] = 1.0
    lab_vis = keypoint_labels(pts, T, K, corners, (32, 40), (1.0, 3.0), depth, 0.0375)
    assert lab_vis[0].tolist() == [0, 0] and lab_vis[1].tolist() == [0, 1]
    # a rigid motion of the cloud with the matching GT gives the same labels
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    T2 = np.eye(4)
    T2[:3, :3], T2[:3, 3] = R.T, [0.1, -0.2, 0.3]
    moved = (R @ (pts - T2[:3, 3]).T).T
    np.testing.assert_array_equal(keypoint_labels(moved, T2, K, corners, (32, 40)), expected)


def test_keypoint_scores_literal():
    torch.manual_seed(0)
    p = torch.nn.functional.normalize(torch.randn(50, 8), dim=1)
    q = torch.nn.functional.normalize(torch.randn(7, 8), dim=1)
    ref = torch.exp(-1.5 * torch.cdist(p, q)).amax(dim=1)
    torch.testing.assert_close(
        keypoint_scores(p, q, alpha=1.5, chunk=13), ref, atol=1e-5, rtol=1e-5
    )


def test_keypoint_scores_gradient_is_the_literal_s():
    """Through the normalisation the adapter applies (the scores assume unit features): the
    gradients of the raw features equal autograd's through the literal cdist / amax form."""
    torch.manual_seed(1)
    p0, q0 = torch.randn(60, 8, dtype=torch.float64), torch.randn(9, 8, dtype=torch.float64)
    g = torch.rand(60, dtype=torch.float64)
    unit = torch.nn.functional.normalize
    grads = []
    for f in (
        lambda p, q: keypoint_scores(unit(p, dim=1), unit(q, dim=1), alpha=1.5, chunk=7),
        lambda p, q: torch.exp(-1.5 * torch.cdist(unit(p, dim=1), unit(q, dim=1))).amax(dim=1),
    ):
        p, q = p0.clone().requires_grad_(), q0.clone().requires_grad_()
        f(p, q).backward(g)
        grads.append((p.grad, q.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    torch.testing.assert_close(grads[0][1], grads[1][1])


def _scene(seed=0, h=32, w=40, c=8):
    """A fronto-parallel plane 2 m away; one point per pixel; point features = pixel features."""
    g = torch.Generator().manual_seed(seed)
    img_f = torch.randn(1, c, h, w, generator=g)
    vv, uu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    pts_cam = np.stack(
        [(uv[:, 0] - 20) * 2 / 100, (uv[:, 1] - 16) * 2 / 100, np.full(len(uv), 2.0)], 1
    )
    T = np.eye(4)
    T[:3, 3] = [0.05, 0.0, 0.1]
    pts = pts_cam - T[:3, 3]
    pcd_f = img_f[0][:, uv[:, 1], uv[:, 0]].t() + 0.05 * torch.randn(len(uv), c, generator=g)
    batch = {
        "image": _squares_image(h, w)[None],
        "depth_m": torch.full((1, h, w), 2.0),
        "K": torch.as_tensor(K, dtype=torch.float32),
        "T_cam_cloud": torch.as_tensor(T, dtype=torch.float32),
    }
    out = {
        "img_feats_f": img_f.requires_grad_(True),
        "pcd_feats_f": pcd_f.requires_grad_(True),
        "points_f": torch.as_tensor(pts, dtype=torch.float32),
    }
    return out, batch


def test_proxy_losses_match_literal_and_backprop():
    ad = build_adapter("ldf_i2p", min_detected=10, fine_dim=8, coarse_dim=16, coarse_grid=(4, 8))
    assert isinstance(ad, LDFI2PProxyAdapter)
    assert ad.label == "LDF-I2P (proxy)" and ad.schedule == "two_stage"
    out, batch = _scene()
    losses = ad.extra_losses(out, batch)
    corners = shi_tomasi_corners(batch["image"])
    f = torch.nn.functional.normalize
    kp = f(out["img_feats_f"][0][:, corners[:, 1], corners[:, 0]].t(), dim=1)
    s = torch.exp(-torch.cdist(f(out["pcd_feats_f"], dim=1), kp)).amax(1)
    lab = keypoint_labels(
        out["points_f"].numpy().astype(np.float64),
        batch["T_cam_cloud"].numpy(),
        K,
        corners,
        (32, 40),
        (1.0, 3.0),
        batch["depth_m"][0].numpy(),
        0.0375,
    )
    assert lab[:, 0].sum() >= 4 and lab[:, 1].sum() > lab[:, 0].sum()
    lab = torch.as_tensor(lab)
    ref = 0.2 * (((s - lab[:, 0]) ** 2).mean() + ((s - lab[:, 1]) ** 2).mean())
    assert losses["ldf/key"].item() == pytest.approx(ref.item(), rel=1e-4)
    assert losses["ldf/kp_circle"].item() > 0  # detected points (s ~ 1) with positives
    sum(losses.values()).backward()
    assert out["img_feats_f"].grad.abs().sum() > 0 and out["pcd_feats_f"].grad.abs().sum() > 0


def test_kp_circle_needs_enough_detections_and_uses_matr_circle_loss():
    out, batch = _scene(1)
    ad = build_adapter("ldf_i2p", min_detected=10**6, fine_dim=8)
    assert ad.extra_losses(out, batch)["ldf/kp_circle"].item() == 0.0
    # with every point detected and max_pairs above both counts the loss is deterministic
    ad = build_adapter("ldf_i2p", min_detected=1, max_pairs=10**6, fine_dim=8)
    got = ad.extra_losses(out, batch)["ldf/kp_circle"]
    corners = shi_tomasi_corners(batch["image"])
    f = torch.nn.functional.normalize
    kp = f(out["img_feats_f"][0][:, corners[:, 1], corners[:, 0]].t(), dim=1)
    pn = f(out["pcd_feats_f"], dim=1)
    Kt, T = batch["K"].double(), batch["T_cam_cloud"].double()
    u, v = torch.as_tensor(corners[:, 0]).double(), torch.as_tensor(corners[:, 1]).double()
    kp3 = torch.stack([(u - Kt[0, 2]) * 2 / Kt[0, 0], (v - Kt[1, 2]) * 2 / Kt[1, 1], 2 + 0 * u], 1)
    cam = out["points_f"].double() @ T[:3, :3].T + T[:3, 3]
    s = torch.exp(-torch.cdist(pn, kp)).amax(1)
    det = s >= 0.35
    geo = torch.cdist(kp3, cam[det]).float()
    d = torch.cdist(kp, pn[det]) ** 2
    ref = 0.16 * circle_loss(d, geo < 0.0375, geo > 0.1, log_scale=24.0)
    # the adapter samples its own order of the pairs; the loss is order-invariant
    assert got.item() == pytest.approx(ref.item(), rel=1e-3)
