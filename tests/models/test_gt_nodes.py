"""Ground-truth node correspondences: a hand-made case and MATR's literal per-pair test, for both
forms of the overlap counts (the compiled kernel, _gt_nodes.cpp, and the numpy one)."""

import numpy as np
import pytest
import torch

from oca_bench.models import patches as P
from oca_bench.models.patches import (
    gt_node_correspondences,
    image_node_mask,
    image_patches,
    point_to_node_partition,
)

K = torch.tensor([[8.0, 0.0, 3.5], [0.0, 8.0, 3.5], [0.0, 0.0, 1.0]])


@pytest.fixture(params=["compiled", "numpy"], autouse=True)
def counts(request, monkeypatch):
    """Every test here runs with each form of the overlap counts (compiled: where built)."""
    if request.param == "compiled" and not P._use_kernel():
        pytest.skip("the compiled kernels are not built")
    monkeypatch.setattr(P, "_use_kernel", lambda: request.param == "compiled")
    return request.param


def _pix_to_cam(u, v, z=1.0):
    return [(u - 3.5) * z / 8.0, (v - 3.5) * z / 8.0, z]


def test_hand_made_overlaps():
    depth = torch.zeros(8, 8)
    depth[:4, :4] = 1.0  # node 0 (rows 0-3, cols 0-3): 16 valid pixels; node 1 has no depth
    patches = image_patches((8, 8), (2, 2), num_levels=1, stride=1)
    pts = [_pix_to_cam(u, 0) for u in range(4)]  # exactly on 4 pixels of node 0
    p = _pix_to_cam(1, 1)
    pts.append([p[0] + 0.03, p[1], p[2]])  # 3 cm off: in 3D range, 0.24 px off in 2D
    pts += [_pix_to_cam(5, 1), _pix_to_cam(6, 1)]  # in node 1's pixels, which have no depth
    pts = torch.tensor(pts)
    patch_idx = torch.tensor([[0, 1, 2, 3, 4], [5, 6, 7, 7, 7]])
    patch_mask = torch.tensor([[True] * 5, [True, True, False, False, False]])
    node_mask = torch.tensor([True, True])
    out = gt_node_correspondences(
        patches,
        depth,
        K,
        pts,
        patch_idx,
        patch_mask,
        node_mask,
        torch.eye(4),
        radius_3d=0.0375,
        radius_2d=0.2,
    )
    assert out["img_idx"].tolist() == [0] and out["pcd_idx"].tolist() == [0]
    torch.testing.assert_close(out["overlap_img"], torch.tensor([4 / 16]))
    torch.testing.assert_close(out["overlap_pcd"], torch.tensor([4 / 5]))
    # a looser 2D radius lets the off-pixel point (and its nearest pixel) count
    out = gt_node_correspondences(
        patches,
        depth,
        K,
        pts,
        patch_idx,
        patch_mask,
        node_mask,
        torch.eye(4),
        radius_3d=0.0375,
        radius_2d=1.0,
    )
    torch.testing.assert_close(out["overlap_img"], torch.tensor([5 / 16]))
    torch.testing.assert_close(out["overlap_pcd"], torch.tensor([5 / 5]))
    torch.testing.assert_close(out["overlap_min"], torch.tensor([5 / 16]))
    # an invalid point node never matches
    out = gt_node_correspondences(
        patches, depth, K, pts, patch_idx, patch_mask, torch.tensor([False, True]), torch.eye(4)
    )
    assert len(out["img_idx"]) == 0


def literal_overlaps(patches, depth, K, pts, patch_idx, patch_mask, node_mask, T, r3, r2):
    """MATR's per-pair test (docs/reference.md M2.7), dense distance matrices, written plainly."""
    H, W = depth.shape
    depth, K, T = depth.numpy().astype(np.float64), K.numpy().astype(np.float64), T.numpy()
    pts_cam = pts.numpy().astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    result = {}
    offset = 0
    for level in patches:
        for a, ids in enumerate(level.numpy()):
            u, v = ids % W, ids // W
            z = depth[v, u]
            ok = z > 0
            if not ok.any():
                continue
            pix = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)[ok]
            pix_uv = np.stack([u, v], 1)[ok].astype(np.float64)
            for b in range(len(patch_idx)):
                if not node_mask[b]:
                    continue
                q = pts_cam[patch_idx[b][patch_mask[b]].numpy()]
                if len(q) == 0:
                    continue
                q_uv = q[:, :2] / q[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                D = np.linalg.norm(pix[:, None] - q[None], axis=-1)
                j = D.argmin(1)
                ov_i = (D[np.arange(len(pix)), j] < r3) & (
                    np.linalg.norm(pix_uv - q_uv[j], axis=1) < r2
                )
                i = D.argmin(0)
                ov_p = (D[i, np.arange(len(q))] < r3) & (
                    np.linalg.norm(q_uv - pix_uv[i], axis=1) < r2
                )
                if ov_i.any() and ov_p.any():
                    result[(offset + a, b)] = (ov_i.mean(), ov_p.mean())
        offset += len(level)
    return result


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_literal_dense_version(seed):
    from toy_batch import toy_batch

    b = toy_batch(seed, image_hw=(48, 64), max_points=1024, base_voxel_m=0.05, radius_2d=2.0)
    patches = image_patches((48, 64), (6, 8), num_levels=2, stride=2)
    depth = b["depth_m"][0]
    nodes = b["points_list"][3]
    part = point_to_node_partition(b["points"], nodes, 32)
    node_mask = part["node_size"] > 5
    assert image_node_mask(depth, patches).any()
    out = gt_node_correspondences(
        patches,
        depth,
        b["K"],
        b["points"],
        part["patch_idx"],
        part["patch_mask"],
        node_mask,
        b["T_cam_cloud"],
        radius_3d=0.0375,
        radius_2d=2.0,
    )
    ref = literal_overlaps(
        patches,
        depth,
        b["K"],
        b["points"],
        part["patch_idx"],
        part["patch_mask"],
        node_mask,
        b["T_cam_cloud"],
        0.0375,
        2.0,
    )
    got = {
        (int(a), int(c)): (float(oi), float(op))
        for a, c, oi, op in zip(
            out["img_idx"], out["pcd_idx"], out["overlap_img"], out["overlap_pcd"]
        )
    }
    assert len(ref) > 10
    assert set(got) == set(ref)
    for key, (oi, op) in ref.items():
        assert got[key] == pytest.approx((oi, op), abs=1e-6)


def test_exact_ties_go_to_the_patch_s_first_entry_and_pixel_as_matr_s_argmin(counts):
    """A pixel equidistant in 3D to two entries of one patch (the first near its projection, the
    second far), and entries equidistant to two pixels: the compiled counts take the first of
    each, as MATR's argmin over the patch (the literal test); the numpy form takes the KD-tree's
    pair order (tests/models/test_nonbackbone_speedups.py checks that one)."""
    if counts != "compiled":
        pytest.skip("the numpy form breaks ties by the KD-tree's pair order, not MATR's argmin")
    W = H = 8
    Kt = torch.eye(3)  # pixel (u, v) -> ray (u, v, 1)
    depth = torch.ones(H, W)
    pts = []
    for u in range(0, W, 2):
        for v in range(0, H, 2):  # entries 0.25 from pixel (u, v) in 3D, 0.25 / 1.0 px in 2D
            pts += [[u + 0.25, v, 1.0], [u, v, 1.25]]
    pts = torch.tensor(pts, dtype=torch.float64).float()
    patch_idx = torch.arange(len(pts)).reshape(4, -1)
    mask = torch.ones_like(patch_idx, dtype=torch.bool)
    nodes = torch.ones(4, dtype=torch.bool)
    patches = image_patches((H, W), (2, 2), num_levels=2, stride=1)
    for r2 in (0.5, 2.0):
        args = (patches, depth, Kt, pts, patch_idx, mask, nodes, torch.eye(4))
        out = gt_node_correspondences(*args, radius_3d=0.3, radius_2d=r2)
        got = {
            (int(a), int(c)): (float(oi), float(op))
            for a, c, oi, op in zip(
                out["img_idx"], out["pcd_idx"], out["overlap_img"], out["overlap_pcd"]
            )
        }
        ref = literal_overlaps(*args, 0.3, r2)
        assert set(got) == set(ref) and len(ref) > 0
        for key, (oi, op) in ref.items():
            assert got[key] == pytest.approx((oi, op), abs=1e-6)
