"""Circle losses against their formulas, written out with loops."""

import math

import pytest
import torch

from oca_bench.models.losses import (
    CoarseCircleLoss,
    FineCircleLoss,
    MatrLoss,
    circle_loss,
    info_nce,
)


def literal_circle(D, P, Q, gamma, dp=0.1, dn=1.4, op=0.1, on=1.4, scales=None):
    N, M = D.shape
    D, P, Q = D.tolist(), P.tolist(), Q.tolist()
    S = scales.tolist() if scales is not None else [[1.0] * M for _ in range(N)]

    def side(rows):
        losses = []
        for idx in rows:
            lp, ln, has_p, has_n = [], [], False, False
            for d, p, q, s in idx:
                wp = max(0.0, d - op) * s if p else 0.0
                wn = max(0.0, on - d) if q else 0.0
                lp.append(gamma * (d - dp) * wp)
                ln.append(gamma * (dn - d) * wn)
                has_p |= bool(p)
                has_n |= bool(q)
            if has_p and has_n:
                lse = math.log(sum(map(math.exp, lp))) + math.log(sum(map(math.exp, ln)))
                losses.append(math.log1p(math.exp(lse)) / gamma)
        return sum(losses) / len(losses) if losses else 0.0

    rows = [[(D[i][j], P[i][j], Q[i][j], S[i][j]) for j in range(M)] for i in range(N)]
    cols = [[(D[i][j], P[i][j], Q[i][j], S[i][j]) for i in range(N)] for j in range(M)]
    return (side(rows) + side(cols)) / 2


def test_circle_loss_matches_formula():
    g = torch.Generator().manual_seed(0)
    D = torch.rand(6, 5, generator=g, dtype=torch.float64) * 2
    P = torch.rand(6, 5, generator=g) < 0.3
    Q = (torch.rand(6, 5, generator=g) < 0.6) & ~P
    scales = torch.rand(6, 5, generator=g, dtype=torch.float64)
    for gamma, sc in ((40.0, None), (24.0, scales)):
        got = circle_loss(D, P, Q, gamma, pos_scales=sc)
        ref = literal_circle(D, P, Q, gamma, scales=sc)
        assert abs(float(got) - ref) < 1e-9


def test_circle_loss_gradients_pull_and_push():
    D = torch.tensor([[0.5, 1.0], [1.2, 0.4]], requires_grad=True)
    P = torch.tensor([[True, False], [False, True]])
    loss = circle_loss(D, P, ~P, 40.0)
    loss.backward()
    assert (D.grad[P] > 0).all()  # positives: decreasing D lowers the loss
    assert (D.grad[~P] < 0).all()  # negatives: increasing D lowers the loss


def test_circle_loss_without_valid_rows_is_zero_with_graph():
    D = torch.rand(3, 3, requires_grad=True)
    none, every = torch.zeros(3, 3, dtype=torch.bool), torch.ones(3, 3, dtype=torch.bool)
    loss = circle_loss(D, none, every, 40)
    assert float(loss.detach()) == 0.0 and loss.requires_grad


def test_coarse_loss_masks_and_matr_bug_flag():
    D = torch.rand(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    D[1, 1] = 0.05  # a close pair: a hard negative, so the bug's extra negative shows
    gi, gp = torch.tensor([0, 1, 2, 1]), torch.tensor([0, 1, 2, 0])
    omin = torch.tensor([0.5, 0.1, 0.25, 0.5])
    omax = torch.tensor([0.9, 0.6, 0.3, 0.7])
    fixed = CoarseCircleLoss()(D, gi, gp, omin, omax)
    Omin = torch.zeros(4, 3, dtype=torch.float64)
    Omax = torch.zeros(4, 3, dtype=torch.float64)
    Omin[gi, gp], Omax[gi, gp] = omin.double(), omax.double()
    ref = literal_circle(D, Omin > 0.3, Omax < 0.2, 40.0, scales=Omin.sqrt())
    assert abs(float(fixed) - ref) < 1e-9
    bug = CoarseCircleLoss(matr_overlap_bug=True)(D, gi, gp, omin, omax)
    ref_bug = literal_circle(D, Omin > 0.3, Omin < 0.2, 40.0, scales=Omin.sqrt())
    assert abs(float(bug) - ref_bug) < 1e-9
    assert abs(float(bug) - float(fixed)) > 1e-6  # pair (1, 1) is a negative only with the bug


def three_far_pairs():
    """3 GT pixel-point pairs on a 20x20 image, far apart in 2D and 3D (depth 1 m everywhere):
    (H, W, K, depth (1, H, W), uv (3, 2), points (3, 3) in the camera frame)."""
    H, W = 20, 20
    K = torch.tensor([[10.0, 0, 9.5], [0, 10.0, 9.5], [0, 0, 1]])
    depth = torch.ones(1, H, W)
    uv = torch.tensor([[2, 2], [10, 10], [17, 3]])
    pts = torch.stack([(uv[:, 0] - 9.5) / 10.0, (uv[:, 1] - 9.5) / 10.0, torch.ones(3)], 1)
    return H, W, K, depth, uv, pts


def test_fine_loss_positive_negative_construction():
    # features identical for pair 0 only
    H, W, K, depth, uv, pts = three_far_pairs()
    img_f = torch.randn(1, 4, H, W)
    pcd_f = torch.randn(3, 4)
    pcd_f[0] = img_f[0, :, 2, 2]
    loss, recall = FineCircleLoss(positive_radius_2d=8.0, negative_radius_2d=12.0)(
        img_f, pcd_f, uv, torch.arange(3), depth, K, pts, torch.eye(4)
    )
    fi = torch.nn.functional.normalize(img_f[0][:, uv[:, 1], uv[:, 0]].t(), dim=1)
    fp = torch.nn.functional.normalize(pcd_f, dim=1)
    Dsq = ((fi[:, None] - fp[None]) ** 2).sum(-1)
    P = torch.eye(3, dtype=torch.bool)  # only the diagonal is close in 3D and 2D
    d3 = torch.cdist(pts, pts)
    Q = d3 > 0.1
    ref = literal_circle(Dsq.double(), P, Q, 24.0)
    assert abs(float(loss) - ref) < 1e-5
    assert 0.0 <= float(recall) <= 1.0


def literal_info_nce(logits, pos, neg):
    """Row by row, then column by column, as written in the docstring."""
    sides = []
    for L, P, Q in ((logits, pos, neg), (logits.t(), pos.t(), neg.t())):
        rows = []
        for i in range(L.shape[0]):
            if not P[i].any() or not Q[i].any():
                continue
            num = sum(math.exp(float(L[i, j])) for j in range(L.shape[1]) if P[i, j])
            den = sum(math.exp(float(L[i, j])) for j in range(L.shape[1]) if P[i, j] or Q[i, j])
            rows.append(-math.log(num / den))
        sides.append(sum(rows) / len(rows) if rows else 0.0)
    return (sides[0] + sides[1]) / 2


def test_info_nce_matches_literal_and_ignores_neutral_entries():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 5, generator=g, dtype=torch.float64) * 3
    pos = torch.rand(6, 5, generator=g) < 0.25
    neg = ~pos & (torch.rand(6, 5, generator=g) < 0.7)  # the rest: neither
    pos[5] = False  # a row without positives is left out
    got = info_nce(logits, pos, neg)
    assert abs(float(got) - literal_info_nce(logits, pos, neg)) < 1e-10
    # a neutral entry does not change the loss
    neutral = ~pos & ~neg
    bumped = logits.clone()
    bumped[neutral] += 100.0
    assert abs(float(info_nce(bumped, pos, neg)) - float(got)) < 1e-10
    # gradients raise positive logits and lower negative ones
    x = logits.clone().requires_grad_(True)
    info_nce(x, pos, neg).backward()
    assert (x.grad[pos & pos.any(1, keepdim=True)] <= 0).all()
    assert (x.grad[neg] >= 0).all()


def test_fine_loss_infonce_kind():
    H, W, K, depth, uv, pts = three_far_pairs()
    img_f = torch.randn(1, 4, H, W)
    pcd_f = torch.randn(3, 4)
    loss, _ = FineCircleLoss(kind="infonce", temperature=0.1)(
        img_f, pcd_f, uv, torch.arange(3), depth, K, pts, torch.eye(4)
    )
    fi = torch.nn.functional.normalize(img_f[0][:, uv[:, 1], uv[:, 0]].t(), dim=1)
    fp = torch.nn.functional.normalize(pcd_f, dim=1)
    ref = literal_info_nce(
        (fi @ fp.t() / 0.1).double(), torch.eye(3, dtype=torch.bool), torch.cdist(pts, pts) > 0.1
    )
    assert abs(float(loss) - ref) < 1e-4
    try:
        FineCircleLoss(kind="dice")
    except ValueError as e:
        assert "infonce" in str(e)
    else:
        raise AssertionError("unknown kind accepted")


def test_fine_patch_loss_matches_a_literal_per_patch_computation():
    """Two GT patch pairs on a 6x8 image; positives / negatives and the InfoNCE built by hand."""
    from oca_bench.models.losses import FinePatchLoss

    g = torch.Generator().manual_seed(0)
    H, W, C = 6, 8, 4
    K = torch.tensor([[4.0, 0, 3.5], [0, 4.0, 2.5], [0, 0, 1]])
    depth = torch.full((1, H, W), 2.0)
    depth[0, 0, 0] = 0.0  # one pixel without depth
    points = torch.tensor(
        [[-1.75, -1.25, 2.0], [0.25, -1.25, 2.0], [-1.25, 0.25, 2.0], [1.0, 1.0, 2.0]]
    )
    # pixel (u, v) back-projects to ((u - 3.5) / 2, (v - 2.5) / 2, 2): point 0 = pixel (0, 0)
    out = {
        "img_patches": [torch.tensor([[0, 1, 8, 9], [4, 5, 12, 13], [2, 3, 10, 11]])],
        "gt_node_img": torch.tensor([0, 1, 2]),
        "gt_node_pcd": torch.tensor([0, 1, 0]),
        "gt_node_overlap_min": torch.tensor([0.5, 0.6, 0.1]),  # the third is below 0.3
        "pcd_patch_idx": torch.tensor([[0, 2, 4], [1, 3, 4]]),  # 4 = padding
        "pcd_patch_mask": torch.tensor([[True, True, False], [True, True, False]]),
    }
    img_f = torch.randn(1, C, H, W, generator=g)
    pcd_f = torch.randn(4, C, generator=g)
    loss_fn = FinePatchLoss(
        positive_radius_3d=0.3,
        negative_radius_3d=0.6,
        positive_radius_2d=1.5,
        negative_radius_2d=2.5,
        kind="infonce",
        temperature=0.5,
    )
    batch = {"depth_m": depth, "K": K, "points": points, "T_cam_cloud": torch.eye(4)}
    loss, recall = loss_fn({**out, "img_feats_f": img_f, "pcd_feats_f": pcd_f}, batch)
    fi = torch.nn.functional.normalize(img_f[0].reshape(C, -1).t(), dim=1)
    fp = torch.nn.functional.normalize(pcd_f, dim=1)
    L, P, Q = [], [], []
    for node_i, node_p in ((0, 0), (1, 1)):
        pix = out["img_patches"][0][node_i].tolist()
        pts = [0, 2] if node_p == 0 else [1, 3]
        lg, pp, qq = (
            torch.zeros(4, 3),
            torch.zeros(4, 3, dtype=torch.bool),
            torch.zeros(4, 3, dtype=torch.bool),
        )
        for a, px in enumerate(pix):
            u, v = px % W, px // W
            z = float(depth[0, v, u])
            p3 = torch.tensor([(u - 3.5) * z / 4, (v - 2.5) * z / 4, z])
            for b, j in enumerate(pts):
                q = points[j]
                q2 = torch.tensor([q[0] / q[2] * 4 + 3.5, q[1] / q[2] * 4 + 2.5])
                d2 = float(torch.dist(torch.tensor([u, v], dtype=torch.float32), q2))
                d3 = float(torch.dist(p3, q))
                lg[a, b] = float(fi[px] @ fp[j]) / 0.5
                pp[a, b] = z > 0 and d3 < 0.3 and d2 < 1.5
                qq[a, b] = d2 > 2.5 or (z > 0 and d3 > 0.6)
        L.append(lg), P.append(pp), Q.append(qq)
    ref = info_nce(torch.stack(L).double(), torch.stack(P), torch.stack(Q))
    assert abs(float(loss) - float(ref)) < 1e-5
    assert torch.stack(P).any()  # the construction has positives ...
    assert not torch.stack(P)[0, 0].any()  # ... but not for the pixel without depth
    assert 0.0 <= float(recall) <= 1.0
    with pytest.raises(KeyError, match="img_patches"):  # needs the skeleton's patches, GT pairs
        loss_fn({"img_feats_f": img_f, "pcd_feats_f": pcd_f}, batch)


def test_batched_losses_equal_their_matrices_one_by_one():
    g = torch.Generator().manual_seed(1)
    D = torch.rand(3, 5, 4, generator=g, dtype=torch.float64) * 2
    pos = torch.rand(3, 5, 4, generator=g) < 0.3
    neg = ~pos
    # batched rows and columns pool over the batch: the mean of per-matrix row means when every
    # matrix has the same number of valid rows and columns
    pos[:, :, 0] = True
    pos[:, 0, :] = True
    neg[:, 1:, 1:] = True
    neg[:, 0, 1] = neg[:, 1, 0] = True
    for fn, args in ((circle_loss, (24.0,)), (info_nce, ())):
        x = D if fn is circle_loss else -D
        got = fn(x, pos, neg, *args)
        ref = sum(fn(x[i], pos[i], neg[i], *args) for i in range(3)) / 3
        assert abs(float(got) - float(ref)) < 1e-9


def test_coarse_loss_infonce_kind_uses_the_same_masks():
    D = torch.rand(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 2
    gi, gp = torch.tensor([0, 1, 2, 1]), torch.tensor([0, 1, 2, 0])
    omin = torch.tensor([0.5, 0.1, 0.35, 0.5])
    omax = torch.tensor([0.9, 0.6, 0.4, 0.7])
    got = CoarseCircleLoss(kind="infonce", temperature=0.2)(D, gi, gp, omin, omax)
    Omin = torch.zeros(4, 3, dtype=torch.float64)
    Omax = torch.zeros(4, 3, dtype=torch.float64)
    Omin[gi, gp], Omax[gi, gp] = omin.double(), omax.double()
    ref = literal_info_nce(-D / 0.2, Omin > 0.3, Omax < 0.2)
    assert abs(float(got) - ref) < 1e-10
    with pytest.raises(ValueError, match="infonce"):
        CoarseCircleLoss(kind="hinge")


def test_only_the_image_wide_fine_loss_reads_the_gt_pixel_point_pairs():
    patch = {"kind": "infonce", "max_patches": 4}
    for fine_patches, uses in ((None, True), ({}, True), (patch, False)):
        assert MatrLoss.uses_gt_correspondences(fine_patches) is uses
        assert (MatrLoss(fine_patches=fine_patches).fine_patches is None) is uses
