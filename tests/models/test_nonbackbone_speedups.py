"""The speed-ups of the skeleton's non-backbone parts (GT node pairs, losses) compute what the
code they replaced computed (issue 28): each is compared with that code, kept here as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from oca_bench.models.patches import (
    _nearest_per_key,
    gt_node_correspondences,
    image_patches,
    point_to_node_partition,
)


def _first_per_key(keys: np.ndarray) -> np.ndarray:
    """Index of the first occurrence of each distinct key (entries are sorted by distance)."""
    _, first = np.unique(keys, return_index=True)
    return first


def _gt_sorted(
    patches: list[torch.Tensor],
    depth_m: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    patch_idx: torch.Tensor,
    patch_mask: torch.Tensor,
    pcd_node_mask: torch.Tensor,
    T_cam_cloud: torch.Tensor,
    radius_3d: float = 0.0375,
    radius_2d: float = 8.0,
) -> dict[str, torch.Tensor]:
    """gt_node_correspondences as it was: a stable sort by distance, then the first entry
    per key by np.unique."""
    device = points.device
    H, W = depth_m.shape[-2:]
    depth = depth_m.detach().reshape(-1).cpu().double().numpy()
    Kn = K.detach().cpu().double().numpy()
    T = T_cam_cloud.detach().cpu().double().numpy()
    pts = points.detach().cpu().double().numpy()
    pidx = patch_idx.detach().cpu().numpy()
    pmask = patch_mask.detach().cpu().numpy() & pcd_node_mask.detach().cpu().numpy()[:, None]
    Nc = pidx.shape[0]

    # valid patch points in the camera frame with their node and projection
    node_rows, slot = np.nonzero(pmask)
    q_ids = pidx[node_rows, slot]
    q_cam = pts[q_ids] @ T[:3, :3].T + T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        q_uv = q_cam[:, :2] / q_cam[:, 2:3] * Kn[[0, 1], [0, 1]] + Kn[[0, 1], [2, 2]]
    q_uv[q_cam[:, 2] <= 0] = np.inf
    valid_points_per_node = np.bincount(node_rows, minlength=Nc)

    empty = {
        k: torch.zeros(0, dtype=torch.int64 if k.endswith("idx") else torch.float32, device=device)
        for k in ("img_idx", "pcd_idx", "overlap_img", "overlap_pcd", "overlap_min", "overlap_max")
    }
    if len(q_ids) == 0:
        return empty

    patches_np = [p.detach().cpu().numpy() for p in patches]
    offsets = np.cumsum([0] + [len(p) for p in patches_np])
    out_img, out_pcd, out_oi, out_op = [], [], [], []
    # every kept pixel with depth (levels usually keep the same pixels), searched once
    flat = np.unique(np.concatenate([p.reshape(-1) for p in patches_np]))
    z = depth[flat]
    flat, z = flat[z > 0], z[z > 0]
    if len(flat) == 0:
        return empty
    u, v = (flat % W).astype(np.float64), (flat // W).astype(np.float64)
    pix_cam = np.stack([(u - Kn[0, 2]) * z / Kn[0, 0], (v - Kn[1, 2]) * z / Kn[1, 1], z], axis=1)
    pix_uv = np.stack([u, v], axis=1)
    pairs = cKDTree(pix_cam).sparse_distance_matrix(
        cKDTree(q_cam), radius_3d, output_type="ndarray"
    )
    pi_all, qi_all, d_all = pairs["i"], pairs["j"], pairs["v"]
    keep = d_all < radius_3d
    order = np.argsort(d_all[keep], kind="stable")  # nearest first, for _first_per_key
    pi_all, qi_all, d_all = pi_all[keep][order], qi_all[keep][order], d_all[keep][order]
    if len(pi_all) == 0:
        return empty
    d2_all = np.linalg.norm(pix_uv[pi_all] - q_uv[qi_all], axis=1)
    pcd_node_all = node_rows[qi_all]
    # pixel side, the same at every level: the nearest point of each point patch for every
    # pixel (a level keeps a pixel or not, so its first entry per key is the level's too)
    first = _first_per_key(pi_all * Nc + pcd_node_all)
    first = first[d2_all[first] < radius_2d]
    ok_pixel, ok_pcd_node = pi_all[first], pcd_node_all[first]
    for level, pl in enumerate(patches_np):
        n_l, p_l = pl.shape
        node_lookup = np.full(H * W, -1, dtype=np.int64)
        node_lookup[pl.reshape(-1)] = np.repeat(np.arange(n_l), p_l)
        node_of_pix = node_lookup[flat]  # (P_valid,) -1 = not kept at this level
        valid_pixels_per_node = np.bincount(node_of_pix[node_of_pix >= 0], minlength=n_l)
        img_node_all = node_of_pix[pi_all]
        at_level = img_node_all >= 0
        if not at_level.any():
            continue
        # per (image node, point node) pair: counts on a dense n_l x Nc grid, row-major
        a_ok = node_of_pix[ok_pixel]
        m = a_ok >= 0
        cnt_i = np.bincount(a_ok[m] * Nc + ok_pcd_node[m], minlength=n_l * Nc)
        # point side: nearest pixel of each image patch for every point
        qi, d2 = qi_all[at_level], d2_all[at_level]
        img_node, pcd_node = img_node_all[at_level], pcd_node_all[at_level]
        sel = _first_per_key(qi * n_l + img_node)
        sel = sel[d2[sel] < radius_2d]
        cnt_p = np.bincount(img_node[sel] * Nc + pcd_node[sel], minlength=n_l * Nc)
        keys = np.flatnonzero((cnt_i > 0) & (cnt_p > 0))  # ascending, as intersect1d's
        a, b = keys // Nc, keys % Nc
        out_img.append(offsets[level] + a)
        out_pcd.append(b)
        out_oi.append(cnt_i[keys] / valid_pixels_per_node[a])
        out_op.append(cnt_p[keys] / valid_points_per_node[b])
    if not out_img or sum(len(x) for x in out_img) == 0:
        return empty
    oi = torch.from_numpy(np.concatenate(out_oi)).float().to(device)
    op = torch.from_numpy(np.concatenate(out_op)).float().to(device)
    return {
        "img_idx": torch.from_numpy(np.concatenate(out_img).astype(np.int64)).to(device),
        "pcd_idx": torch.from_numpy(np.concatenate(out_pcd).astype(np.int64)).to(device),
        "overlap_img": oi,
        "overlap_pcd": op,
        "overlap_min": torch.minimum(oi, op),
        "overlap_max": torch.maximum(oi, op),
    }


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert torch.equal(a[k], b[k]), k


def _toy_gt_args(seed: int, stride: int) -> tuple:
    """gt_node_correspondences' positional arguments for a toy pair: 3 image levels of a 12 x 16
    grid at ``stride``, 1024 points, patches of 32."""
    from toy_batch import toy_batch

    b = toy_batch(seed, image_hw=(48, 64), max_points=1024, base_voxel_m=0.05, radius_2d=2.0)
    patches = image_patches((48, 64), (12, 16), num_levels=3, stride=stride)
    part = point_to_node_partition(b["points"], b["points_list"][3], 32)
    return (
        patches,
        b["depth_m"][0],
        b["K"],
        b["points"],
        part["patch_idx"],
        part["patch_mask"],
        part["node_size"] > 5,
        b["T_cam_cloud"],
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("stride", [2, 3])  # 3: the levels keep other pixels (not nested)
def test_gt_nodes_are_the_sorted_versions(seed, stride, monkeypatch):
    from oca_bench.models import patches as P

    monkeypatch.setattr(P, "_use_kernel", lambda: False)  # the numpy form (compiled: below)
    nested = []
    coarsens = P._coarsens
    monkeypatch.setattr(P, "_coarsens", lambda *a: nested.append(coarsens(*a)) or nested[-1])
    args = _toy_gt_args(seed, stride)
    for r3, r2 in [(0.0375, 2.0), (0.1, 8.0), (0.02, 0.7)]:
        new = gt_node_correspondences(*args, radius_3d=r3, radius_2d=r2)
        assert len(new["img_idx"]) > 0
        _same(new, _gt_sorted(*args, radius_3d=r3, radius_2d=r2))
    assert set(nested) == {stride == 2}  # the winners-of-the-finer-level path, or not


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("stride", [2, 3])
def test_compiled_gt_counts_are_the_numpy_ones(seed, stride, monkeypatch):
    """The compiled overlap counts (_gt_nodes.cpp) give the numpy form's node pairs and overlaps
    on random clouds (no exact distance ties), 3 pyramid levels, three radius pairs."""
    from oca_bench.models import patches as P

    if not P._use_kernel():
        pytest.skip("the compiled kernels are not built")
    args = _toy_gt_args(seed, stride)
    for r3, r2 in [(0.0375, 2.0), (0.1, 8.0), (0.02, 0.7)]:
        compiled = gt_node_correspondences(*args, radius_3d=r3, radius_2d=r2)
        with monkeypatch.context() as m:
            m.setattr(P, "_use_kernel", lambda: False)
            numpy = gt_node_correspondences(*args, radius_3d=r3, radius_2d=r2)
        assert len(numpy["img_idx"]) > 0
        _same(compiled, numpy)


def test_gt_nodes_ties_as_the_stable_sort(monkeypatch):
    """Exact distance ties (a pixel equidistant in 3D to two points of one patch, one near its
    projection and one far): the nearest entry is the one the stable sort put first (the numpy
    form; the compiled one takes MATR's argmin: tests/models/test_gt_nodes.py)."""
    from oca_bench.models import patches as P

    monkeypatch.setattr(P, "_use_kernel", lambda: False)
    W = H = 8
    K = torch.tensor(
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    )  # pixel (u, v) = (u, v, 1)
    depth = torch.ones(H, W)
    pts = []
    for u in range(0, W, 2):
        for v in range(0, H, 2):  # two points 0.25 from pixel (u, v) in 3D, 0.25 / 1.0 px in 2D
            pts += [[u + 0.25, v, 1.0], [u, v, 1.25]]
    pts = torch.tensor(pts, dtype=torch.float64).float()
    n = len(pts)
    patch_idx = torch.arange(n).reshape(4, -1)
    mask = torch.ones_like(patch_idx, dtype=torch.bool)
    patches = image_patches((H, W), (2, 2), num_levels=2, stride=1)
    args = (patches, depth, K, pts, patch_idx, mask, torch.ones(4, dtype=torch.bool), torch.eye(4))
    for r2 in (0.5, 2.0):
        new = gt_node_correspondences(*args, radius_3d=0.3, radius_2d=r2)
        _same(new, _gt_sorted(*args, radius_3d=0.3, radius_2d=r2))


def test_nearest_per_key_slots_made_in_inference_mode_serve_training():
    """Its kept slots, first made under inference mode (a test pass), stay writable outside."""
    from oca_bench.models import patches

    patches._SCRATCH.clear()
    keys, dist = np.array([3, 1, 3]), np.array([0.5, 0.2, 0.1])
    with torch.inference_mode():
        assert _nearest_per_key(keys, dist, 10).tolist() == [1, 2]
    assert _nearest_per_key(keys, dist, 10).tolist() == [1, 2]


@pytest.mark.parametrize("dense_max", [1 << 20, 40])  # 40: the keys numbered by np.unique
def test_nearest_per_key_is_the_first_after_a_stable_sort(dense_max, monkeypatch):
    from oca_bench.models import patches

    monkeypatch.setattr(patches, "DENSE_KEYS_MAX", dense_max)
    monkeypatch.setattr(patches, "_SCRATCH", {})
    g = np.random.default_rng(0)
    keys = g.integers(0, 50, 2000) * 7
    dist = g.integers(0, 20, 2000).astype(np.float64)  # many exact ties
    order = np.argsort(dist, kind="stable")
    _, first = np.unique(keys[order], return_index=True)
    assert np.array_equal(_nearest_per_key(keys, dist, 350), np.sort(order[first]))
    assert len(_nearest_per_key(keys[:0], dist[:0], 350)) == 0
    slots = {t.numel() for t in patches._SCRATCH.values()}
    assert slots == ({350} if dense_max > 350 else {50})  # 50 distinct keys


# ---------------------------------------------------------------- the patch fine loss


def _info_nce_masked_fill(logits, pos_mask, neg_mask):
    """losses.info_nce as it was: masked_fill and bool any."""
    from oca_bench.models.losses import masked_logsumexp

    keep = pos_mask | neg_mask
    masked = logits.masked_fill(~keep, float("-inf"))
    pos_only = logits.masked_fill(~pos_mask, float("-inf"))
    total = logits.sum() * 0.0
    terms = []
    for dim in (-1, -2):  # rows, then columns (of every matrix of a batch)
        valid = pos_mask.any(dim) & neg_mask.any(dim)
        if bool(valid.any()):
            row = masked_logsumexp(masked, dim) - masked_logsumexp(pos_only, dim)
            terms.append(row[valid].mean())
        else:
            terms.append(total)
    return (terms[0] + terms[1]) / 2 + total


def _fine_patch_loss_as_it_was(self, out, batch):
    """FinePatchLoss.forward as it was: a zero added through both whole feature maps, the
    recall's argmax over a masked copy."""
    import torch.nn.functional as F

    from oca_bench.models.image_backbone import pixel_rows
    from oca_bench.models.kpconv import gather_rows
    from oca_bench.util.determinism import randperm

    img_feats_f, pcd_feats_f = out["img_feats_f"], out["pcd_feats_f"]
    depth_m, K, points, T = batch["depth_m"], batch["K"], batch["points"], batch["T_cam_cloud"]
    patches0 = out["img_patches"][0]
    gi, gp = out["gt_node_img"], out["gt_node_pcd"]
    sel = (gi < patches0.shape[0]) & (out["gt_node_overlap_min"] > self.min_overlap)
    gi, gp = gi[sel], gp[sel]
    zero = img_feats_f.sum() * 0.0 + pcd_feats_f.sum() * 0.0
    if len(gi) == 0:
        return zero, zero.detach()
    if len(gi) > self.max_patches:
        pick = randperm(len(gi), gi.device, out.get("generator"))[: self.max_patches]
        gi, gp = gi[pick], gp[pick]
    C, H, W = img_feats_f.shape[1:]
    N = pcd_feats_f.shape[0]
    pix = patches0[gi]
    pts = out["pcd_patch_idx"][gp]
    pmask = out["pcd_patch_mask"][gp]
    ptc = pts.clamp(max=N - 1)
    f_img = F.normalize(gather_rows(pixel_rows(img_feats_f), pix), dim=-1)
    f_pcd = F.normalize(gather_rows(pcd_feats_f, ptc), dim=-1)
    cos = f_img @ f_pcd.transpose(1, 2)
    with torch.no_grad():
        u, v = (pix % W).to(points.dtype), (pix // W).to(points.dtype)
        z = depth_m.reshape(H * W)[pix].to(points.dtype)
        q = points[ptc] @ T[:3, :3].t() + T[:3, 3]
        pos, neg = self.masks(u, v, z, q, K, has_z=z > 0)
        pm = pmask[:, None, :]
        pos, neg = pos & pm, neg & pm
    if self.kind == "infonce":
        loss = _info_nce_masked_fill(cos / self.temperature, pos, neg)
    else:
        loss = self.contrast(cos, pos, neg)
    with torch.no_grad():
        has_pos = pos.any(1)
        best = cos.masked_fill(~pm, -2.0).argmax(1)
        hit = torch.gather(pos, 1, best[:, None, :])[:, 0]
        recall = hit[has_pos].float().mean() if bool(has_pos.any()) else zero.detach()
    return loss + zero, recall


@pytest.fixture(scope="module")
def patch_loss_case():
    """A scale=cpu toy pair through the seeded skeleton: its output with leaf fine features."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from model_golden_lib import build

    module, batches = build()
    module.train()
    b = batches[0]
    with torch.no_grad():
        out = module.model(b, compute_gt=True, match=False)
    return out, b


@pytest.mark.parametrize("kind", ["infonce", "circle"])
@pytest.mark.parametrize("max_patches", [128, 3])
def test_fine_patch_loss_is_the_old_one(patch_loss_case, kind, max_patches):
    from oca_bench.models.losses import FinePatchLoss
    from oca_bench.util.determinism import generator

    out, b = patch_loss_case
    loss_fn = FinePatchLoss(max_patches=max_patches, kind=kind, temperature=0.05)
    res = []
    for fn in (FinePatchLoss.forward, _fine_patch_loss_as_it_was):
        o = dict(out, generator=generator(7))
        for k in ("img_feats_f", "pcd_feats_f"):
            o[k] = out[k].detach().clone().requires_grad_(True)
        loss, recall = fn(loss_fn, o, b)
        loss.backward()
        res.append((loss, recall, o["img_feats_f"].grad, o["pcd_feats_f"].grad))
    (l1, r1, gi1, gp1), (l0, r0, gi0, gp0) = res
    assert float(r1) > 0 and float(l1.detach()) > 0
    assert torch.equal(l1, l0) and torch.equal(r1, r0)
    assert torch.equal(gi1, gi0) and torch.equal(gp1, gp0)


def test_fine_patch_loss_without_pairs_reaches_both_maps(patch_loss_case):
    from oca_bench.models.losses import FinePatchLoss

    out, b = patch_loss_case
    o = dict(out, gt_node_overlap_min=out["gt_node_overlap_min"] * 0.0)  # none above 0.3
    for k in ("img_feats_f", "pcd_feats_f"):
        o[k] = out[k].detach().clone().requires_grad_(True)
    loss, recall = FinePatchLoss()(o, b)
    loss.backward()
    assert float(loss) == 0.0 and float(recall) == 0.0
    assert o["img_feats_f"].grad is not None and o["pcd_feats_f"].grad is not None


@pytest.mark.parametrize("dim", [-1, -2, 0])
def test_any_along_is_any(dim):
    from oca_bench.models.losses import any_along

    m = torch.rand(5, 7, 9, generator=torch.Generator().manual_seed(3)) < 0.1
    assert torch.equal(any_along(m, dim), m.any(dim))
    assert torch.equal(any_along(m[:0], dim), m[:0].any(dim))


def test_compiled_gt_counts_with_a_grid_coarser_than_the_radius(monkeypatch):
    """A tiny 3D radius over a wide cloud: the kernel's grid of at most 2^22 cells then has
    cells wider than the radius (still exact); the numpy form's pairs and overlaps again."""
    from oca_bench.models import patches as P

    if not P._use_kernel():
        pytest.skip("the compiled kernels are not built")
    g = torch.Generator().manual_seed(0)
    H, W = 48, 64
    Kt = torch.tensor([[8.0, 0.0, 32.0], [0.0, 8.0, 24.0], [0.0, 0.0, 1.0]])
    depth = 1.0 + 3.0 * torch.rand(H, W, generator=g)  # up to 4 m: ~12 m wide at the back
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    z = depth
    pix = torch.stack([(u - 32.0) * z / 8.0, (v - 24.0) * z / 8.0, z], -1).reshape(-1, 3)
    pts = (pix[::3] + 4e-4 * torch.randn(pix[::3].shape, generator=g)).float()
    nodes = pts[torch.randperm(len(pts), generator=g)[:40]]
    part = point_to_node_partition(pts, nodes, 64)
    patches = image_patches((H, W), (6, 8), num_levels=2, stride=1)
    args = (patches, depth, Kt, pts, part["patch_idx"], part["patch_mask"])
    args = (*args, part["node_size"] > 0, torch.eye(4))
    compiled = gt_node_correspondences(*args, radius_3d=1e-3, radius_2d=2.0)
    monkeypatch.setattr(P, "_use_kernel", lambda: False)
    numpy = gt_node_correspondences(*args, radius_3d=1e-3, radius_2d=2.0)
    assert len(numpy["img_idx"]) > 10
    _same(compiled, numpy)
