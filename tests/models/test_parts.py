"""Shapes and literal checks of the image backbone, transformer, pyramid, patches, matching."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from oca_bench.models.image_backbone import ImageBackbone, num_groups
from oca_bench.models.image_pyramid import ImagePyramid, level_grids
from oca_bench.models.matching import coarse_mutual_topk, fine_matching, mutual_topk_mask
from oca_bench.models.patches import image_node_mask, image_patches, point_to_node_partition
from oca_bench.models.transformer import FourierEmbedding, FusionTransformer, grid_coordinates


def test_group_norm_rule():
    assert [num_groups(c) for c in (8, 16, 32, 64, 128, 256, 512)] == [1, 2, 4, 8, 16, 32, 32]


@pytest.mark.parametrize("hw,ch", [((48, 64), (8, 16, 32)), ((120, 160), (16, 32, 64))])
def test_image_backbone_shapes(hw, ch):
    net = ImageBackbone(3, ch, fine_dim=12)
    out = net(torch.randn(1, 3, *hw))
    assert out["fine"].shape == (1, 12, *hw)
    assert out["coarse"].shape == (1, ch[2], hw[0] // 8, hw[1] // 8)
    with pytest.raises(ValueError, match="divisible by 8"):
        net(torch.randn(1, 3, 50, 64))


@pytest.mark.parametrize("cin", [1, 3])
def test_image_backbone_maps_are_channels_last_for_grey_and_rgb(cin):
    """A grey (C = 1) image's plain strides also count as channels-last to torch, and its
    convolutions then ran on plain maps; every map the backbone computes is channels-last (and
    the same numbers as on a plain-strided input)."""
    net = ImageBackbone(cin, (8, 16, 32), fine_dim=8).eval()
    seen = []
    for mod in net.modules():
        if isinstance(mod, torch.nn.Conv2d):
            mod.register_forward_hook(lambda m, i, o: seen.append(o))
    image = torch.rand(1, cin, 32, 48)
    with torch.no_grad():
        out = net(image)
        ref = net(image.contiguous(memory_format=torch.channels_last))
    assert seen and all(o.stride()[1] == 1 for o in seen)
    assert torch.allclose(out["fine"], ref["fine"], rtol=1e-5, atol=1e-6)


def test_fourier_embedding_formula():
    emb = FourierEmbedding(10)
    x = torch.tensor([[0.3, -0.7]], dtype=torch.float64)
    y = emb(x)
    assert y.shape == (1, 42) and emb.out_dim(3) == 63
    f = 2.0 ** torch.arange(10, dtype=torch.float64)
    xf = f[:, None] * x[0]  # (F, D): frequency-major, sin then cos per frequency (vision3d)
    per_freq = torch.cat([torch.sin(xf), torch.cos(xf)], dim=1).reshape(-1)
    torch.testing.assert_close(y[0], torch.cat([x[0], per_freq]))
    g = grid_coordinates((3, 4))
    assert g.shape == (12, 2) and g[0].tolist() == [0, 0] and g[-1].tolist() == [1, 1]


def test_fusion_transformer_shares_layers_and_shapes():
    tf = FusionTransformer(img_in_dim=32, pcd_in_dim=48, dim=16, num_heads=4)
    assert len(tf.layers) == 6  # one layer per block, used by both modalities
    out = tf(torch.randn(12, 32), torch.randn(5, 48), (3, 4), torch.randn(5, 3))
    assert out["img_tokens"].shape == (12, 16) and out["pcd_tokens"].shape == (5, 16)
    # permutation equivariance over points (no positional leak other than xyz)
    perm = torch.randperm(5)
    nodes, feats = torch.randn(5, 3), torch.randn(5, 48)
    img = torch.randn(12, 32)
    a = tf(img, feats, (3, 4), nodes)
    b = tf(img, feats[perm], (3, 4), nodes[perm])
    torch.testing.assert_close(a["pcd_tokens"][perm], b["pcd_tokens"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a["img_tokens"], b["img_tokens"], atol=1e-5, rtol=1e-5)


def test_pyramid_paper_node_count():
    pyr = ImagePyramid(dim=8, num_levels=3)
    out = pyr(torch.randn(24 * 32, 8), (24, 32))
    assert out["img_feats_c"].shape == (1008, 8)
    assert out["img_level_offsets"] == [0, 768, 960]
    assert [tuple(x.shape[-2:]) for x in out["img_levels"]] == [(24, 32), (12, 16), (6, 8)]
    assert out["img_node_level"].bincount().tolist() == [768, 192, 48]
    assert level_grids((12, 16), 3) == [(12, 16), (6, 8), (3, 4)]
    with pytest.raises(ValueError, match="divisible"):
        level_grids((6, 8), 3)


def test_image_patches_paper_sizes_and_content():
    p = image_patches((480, 640), (24, 32), 3, 2)
    assert [tuple(x.shape) for x in p] == [(768, 100), (192, 400), (48, 1600)]
    # node (row 1, col 2) of level 0 covers rows 20..39, cols 40..59, every 2nd pixel
    ids = p[0][1 * 32 + 2].numpy()
    v, u = ids // 640, ids % 640
    assert set(v.tolist()) == set(range(20, 40, 2)) and set(u.tolist()) == set(range(40, 60, 2))
    depth = torch.zeros(480, 640)
    depth[21, 41] = 1.0  # odd pixel: not kept -> node invalid
    depth[22, 44] = 1.0  # kept pixel of node (1, 2)
    m = image_node_mask(depth, p)
    assert m.shape == (1008,) and m.sum() == 3  # one node per level


def test_point_to_node_partition_brute_force():
    g = torch.Generator().manual_seed(3)
    pts, nodes = torch.rand(200, 3, generator=g), torch.rand(9, 3, generator=g)
    out = point_to_node_partition(pts, nodes, points_per_patch=16)
    d = torch.cdist(nodes, pts)
    assign = d.argmin(0)
    for j in range(9):
        members = torch.nonzero(assign == j)[:, 0]
        assert out["node_size"][j] == len(members)
        expect = members[d[j, members].argsort()][:16]
        got = out["patch_idx"][j][out["patch_mask"][j]]
        assert got.tolist() == expect.tolist()
        assert (out["patch_idx"][j][~out["patch_mask"][j]] == 200).all()


def test_mutual_topk_mask_literal():
    s = torch.tensor([[0.9, 0.1, 0.3], [0.8, 0.7, 0.2], [0.1, 0.6, 0.5]])
    m = mutual_topk_mask(s, 1, largest=True)
    assert m.tolist() == [[True, False, False], [False, False, False], [False, False, False]]
    m2 = mutual_topk_mask(s, 2, largest=True)
    assert m2.tolist() == [[True, False, True], [True, True, False], [False, True, True]]


def test_mutual_top1_with_valid_columns_equals_topk():
    """``valid_cols``: the amax path gives ``topk``'s marks on the valid columns, both ways,
    and falls back to ``topk`` on a tie (columns not valid are the caller's to mask)."""
    g = torch.Generator().manual_seed(0)
    s = torch.rand(5, 7, 9, generator=g)
    s[1, :, 2] = 0.5  # a tied valid column: topk decides
    valid = torch.rand(5, 9, generator=g) > 0.3
    valid[1, 2] = True
    for largest in (True, False):
        want = mutual_topk_mask(s, 1, largest=largest)
        got = mutual_topk_mask(s, 1, largest=largest, valid_cols=valid)
        assert torch.equal(got & valid[:, None, :], want & valid[:, None, :])
    s2 = torch.rand(4, 6, 3, generator=g)
    all_valid = torch.ones(4, 3, dtype=torch.bool)
    for largest in (True, False):
        assert torch.equal(
            mutual_topk_mask(s2, 1, largest, valid_cols=all_valid), mutual_topk_mask(s2, 1, largest)
        )


def test_coarse_matching_threshold_and_fallback():
    d = torch.tensor([[0.1, 1.5, 1.5], [1.5, 0.9, 1.5], [1.5, 1.5, 0.5], [0.2, 1.5, 1.5]])
    img_mask = torch.tensor([True, True, True, False])
    i, j, s = coarse_mutual_topk(d, img_mask, None, k=1, threshold=0.6, num_correspondences=2)
    # mutual pairs among valid rows: (0,0) 0.1, (1,1) 0.9, (2,2) 0.5; threshold keeps 2 >= n=2
    assert i.tolist() == [0, 2] and j.tolist() == [0, 2]
    torch.testing.assert_close(s, torch.exp(-torch.tensor([0.1, 0.5])))
    i, j, _ = coarse_mutual_topk(d, img_mask, None, k=1, threshold=0.3, num_correspondences=2)
    assert i.tolist() == [0, 2]  # only 1 under 0.3 < n = 2: fall back to the best 2 mutual
    i, j, _ = coarse_mutual_topk(d, None, None, k=1, threshold=0.3, num_correspondences=96)
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 0), (1, 1), (2, 2)]  # (3,0) not mutual


def test_fine_matching_recovers_planted_pairs():
    H, W, C = 8, 8, 6
    patches = image_patches((H, W), (2, 2), 1, 1)  # 4 nodes of 16 pixels
    img = torch.randn(1, C, H, W)
    pts_f = torch.randn(10, C)
    # plant: point 3 copies pixel (u=1, v=2) (node 0), point 7 copies pixel (u=5, v=6) (node 3)
    pts_f[3] = img[0, :, 2, 1] * 2.0
    pts_f[7] = img[0, :, 6, 5]
    patch_idx = torch.tensor([[3, 1, 10], [7, 2, 10]])
    patch_mask = patch_idx < 10
    out = fine_matching(
        img,
        pts_f,
        patches,
        [0],
        patch_idx,
        patch_mask,
        torch.tensor([0, 3]),
        torch.tensor([0, 1]),
        k=1,
        threshold=0.99,
    )
    got = sorted(zip(out["corr_uv"].tolist(), out["corr_point_idx"].tolist()))
    assert got == [([1, 2], 3), ([5, 6], 7)]
    np.testing.assert_allclose(out["corr_scores"].numpy(), 1.0, atol=1e-5)


def _fine_matching_literal(img, pts_f, patches, offsets, patch_idx, patch_mask, ii, jj, k, thr):
    """The matching rule in its plain form: every row normalised, mutual top-k by ``topk``."""
    W = img.shape[-1]
    img_f = F.normalize(img[0].permute(1, 2, 0).reshape(-1, img.shape[1]), dim=1)
    pcd_f = torch.cat([F.normalize(pts_f, dim=1), pts_f.new_zeros(1, pts_f.shape[1])])
    bounds = list(offsets) + [offsets[-1] + len(patches[-1])]
    pairs = set()
    for m in range(len(ii)):
        level = max(lv for lv in range(len(patches)) if ii[m] >= bounds[lv])
        pix = patches[level][ii[m] - bounds[level]]
        pts, mask = patch_idx[jj[m]], patch_mask[jj[m]]
        sim = 0.5 * (torch.bmm(img_f[pix][None], pcd_f[pts].T[None])[0] + 1.0)
        sim = torch.where(mask[None, :], sim, torch.full_like(sim, -1.0))
        row = torch.zeros_like(sim, dtype=torch.bool)
        row.scatter_(1, sim.topk(min(k, sim.shape[1]), dim=1).indices, True)
        col = torch.zeros_like(sim, dtype=torch.bool)
        col.scatter_(0, sim.topk(min(k, sim.shape[0]), dim=0).indices, True)
        for a, b in torch.nonzero(row & col & (sim > thr) & mask[None, :]).tolist():
            pairs.add((int(pix[a]), int(pts[b])))
    pix = torch.tensor(sorted(pairs), dtype=torch.int64).reshape(-1, 2)
    scores = (img_f[pix[:, 0]] * pcd_f[pix[:, 1]]).sum(-1)
    return pix[:, 0] % W, pix[:, 0] // W, pix[:, 1], scores


@pytest.mark.parametrize("case", range(6))
def test_fine_matching_equals_the_literal_rule(case):
    """Bit for bit, with tied pixels (copied features), padded point slots and k = 1 / 2."""
    g = torch.Generator().manual_seed(case)
    H, W, C, N = 12, 16, 8, 40
    patches = image_patches((H, W), (2, 2), 2, 1)
    offsets = [0, len(patches[0])]
    img = torch.randn(1, C, H, W, generator=g).contiguous(memory_format=torch.channels_last)
    if case % 2:  # ties: pixels of a patch with the same feature, a point equal to them
        img[0, :, 1:3, 1:4] = img[0, :, 1:2, 1:2]
    pts_f = torch.randn(N, C, generator=g)
    pts_f[:5] = img[0, :, 1, 1] * 3.0
    patch_idx = torch.randint(0, N, (6, 7), generator=g)
    patch_idx[:3, :2] = torch.arange(2)
    patch_idx[:, -2:] = N  # padding slots
    patch_mask = patch_idx < N
    n_nodes = len(patches[0]) + len(patches[1])
    ii = torch.randint(0, n_nodes, (9,), generator=g)
    ii[0] = 0
    jj = torch.randint(0, 6, (9,), generator=g)
    k = 1 if case < 4 else 2
    out = fine_matching(img, pts_f, patches, offsets, patch_idx, patch_mask, ii, jj, k, 0.5)
    u, v, pt, scores = _fine_matching_literal(
        img, pts_f, patches, offsets, patch_idx, patch_mask, ii, jj, k, 0.5
    )
    assert len(pt) > 0
    assert torch.equal(out["corr_uv"][:, 0], u) and torch.equal(out["corr_uv"][:, 1], v)
    assert torch.equal(out["corr_point_idx"], pt)
    assert torch.equal(out["corr_scores"], scores)
