"""Coarse and fine matching of 2D3D-MATR (inference only; docs/reference.md M2.8-M2.9).

- ``coarse_mutual_topk``: on the valid nodes, mutual top-k by smallest feature distance, keep
  pairs with distance <= threshold; if that leaves fewer than n = min(num_correspondences,
  #mutual) pairs, take the n mutual pairs with the smallest distance instead.
- ``fine_matching``: inside every matched (image patch, point patch): similarity
  s = (cos + 1) / 2 of the L2-normalised fine features, mutual top-k (k = 1 on the 7-Scenes
  config), keep s > threshold; all patch pixels count (also those without depth), padding points
  are masked; duplicates removed; score = cos.

How (the same correspondences and scores as the literal form, bit for bit):

- Only the gathered rows are divided by their norms. The norms are those of all pixels and
  points, as ``F.normalize`` takes them, and an element's quotient does not depend on which
  other elements are divided with it (~1.5 ms a pass: the (H W, C) division).
- With k = 1, a point column's best pixel is found by ``amax`` where it is unique
  (``mutual_topk_mask``'s ``valid_cols``, ``column_top1``), as ``topk(1, dim=-2)`` finds it
  in ~5x the time (a topk along the short pixel axis). Where a valid column's best value is
  tied or NaN, ``topk`` decides, as before: its choice among equal values is its own.
"""

from __future__ import annotations

import torch

from oca_bench.models.image_backbone import pixel_rows


def mutual_topk_mask(
    score: torch.Tensor, k: int, largest: bool, valid_cols: torch.Tensor | None = None
) -> torch.Tensor:
    """(..., R, C) -> bool mask of entries in the top-k of their row AND of their column.

    ``valid_cols`` (..., C) bool: with k = 1, each valid column's best entry is found by
    :func:`column_top1` where that is unique (``topk`` otherwise, as without it); the entries of
    the columns that are not valid are then arbitrary: the caller masks them."""
    R, C = score.shape[-2:]
    if R == 0 or C == 0:
        return torch.zeros_like(score, dtype=torch.bool)
    kr, kc = min(k, C), min(k, R)
    row = torch.zeros_like(score, dtype=torch.bool)
    row.scatter_(-1, score.topk(kr, dim=-1, largest=largest).indices, True)
    col = None
    if valid_cols is not None and k == 1:
        col = column_top1(score, valid_cols, largest)
    if col is None:
        col = torch.zeros_like(score, dtype=torch.bool)
        col.scatter_(-2, score.topk(kc, dim=-2, largest=largest).indices, True)
    return row & col


def column_top1(score: torch.Tensor, valid: torch.Tensor, largest: bool = True):
    """(..., R, C) scores, (..., C) bool valid columns -> bool (..., R, C) marking the best
    (largest, or smallest) entry of each valid column where it is unique, which is what
    ``score.topk(1, dim=-2, largest=largest)`` marks; None when some valid column's best value
    is tied or NaN. Columns that are not valid are marked arbitrarily: the caller masks them."""
    best = score.amax(dim=-2, keepdim=True) if largest else score.amin(dim=-2, keepdim=True)
    hit = score == best
    if bool(((hit.sum(dim=-2) == 1) | ~valid).all()):
        return hit
    return None


def coarse_mutual_topk(
    dist: torch.Tensor,
    img_mask: torch.Tensor | None,
    pcd_mask: torch.Tensor | None,
    k: int = 3,
    threshold: float = 0.75,
    num_correspondences: int = 96,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(Ni, Nc) distances, (Ni,) / (Nc,) bool node masks -> (img_idx, pcd_idx, scores).

    Indices are global node ids (int64 (K,)); scores = exp(-distance) (higher = better), sorted
    by decreasing score.
    """
    Ni, Nc = dist.shape
    dev = dist.device
    img_ids = torch.arange(Ni, device=dev) if img_mask is None else torch.nonzero(img_mask)[:, 0]
    pcd_ids = torch.arange(Nc, device=dev) if pcd_mask is None else torch.nonzero(pcd_mask)[:, 0]
    sub = dist.detach()[img_ids][:, pcd_ids]
    mutual = mutual_topk_mask(sub, k, largest=False)
    r, c = torch.nonzero(mutual, as_tuple=True)
    d = sub[r, c]
    keep = d <= threshold
    n = min(int(num_correspondences), len(d))
    if int(keep.sum()) < n:
        keep = torch.zeros_like(keep)
        keep[d.topk(n, largest=False).indices] = True
    r, c, d = r[keep], c[keep], d[keep]
    order = d.argsort()
    return img_ids[r[order]], pcd_ids[c[order]], torch.exp(-d[order])


def fine_matching(
    img_feats_f: torch.Tensor,
    pcd_feats_f: torch.Tensor,
    img_patches: list[torch.Tensor],
    img_level_offsets: list[int],
    pcd_patch_idx: torch.Tensor,
    pcd_patch_mask: torch.Tensor,
    img_idx: torch.Tensor,
    pcd_idx: torch.Tensor,
    k: int = 1,
    threshold: float = 0.75,
) -> dict[str, torch.Tensor]:
    """Pixel-point correspondences inside matched patch pairs.

    Args:
        img_feats_f: (1, C, H, W) fine image features; pcd_feats_f: (N, C) fine point features.
        img_patches: per level (N_l, P_l) flat pixel ids; img_level_offsets: node-id offsets.
        pcd_patch_idx / pcd_patch_mask: (Nc, k_p) point patches (padding index N).
        img_idx / pcd_idx: (M,) matched global node ids.
    Returns {"corr_pixel": (C,) flat pixel ids v * W + u, "corr_uv": (C, 2) int64 (u, v),
        "corr_point_idx": (C,) int64, "corr_scores": (C,) cosine}.
    """
    C_f, H, W = img_feats_f.shape[1:]
    N = pcd_feats_f.shape[0]
    # rows and their F.normalize denominators; rows are divided once gathered (module doc)
    img_rows = pixel_rows(img_feats_f)  # (HW, C)
    img_den = _denominator(img_rows)
    pcd_rows = torch.cat([pcd_feats_f, pcd_feats_f.new_zeros(1, C_f)], dim=0)  # padding row N
    pcd_den = torch.cat([_denominator(pcd_feats_f), pcd_feats_f.new_full((1, 1), 1e-12)])
    pix_all, pt_all = [], []
    bounds = list(img_level_offsets) + [img_level_offsets[-1] + len(img_patches[-1])]
    for level, patches in enumerate(img_patches):
        sel = (img_idx >= bounds[level]) & (img_idx < bounds[level + 1])
        if not bool(sel.any()):
            continue
        pix = patches[img_idx[sel] - bounds[level]]  # (M_l, P_l)
        pts = pcd_patch_idx[pcd_idx[sel]]  # (M_l, k_p)
        pmask = pcd_patch_mask[pcd_idx[sel]]
        img_f = _unit(img_rows, img_den, pix)  # (M_l, P_l, C)
        pcd_f = _unit(pcd_rows, pcd_den, pts)  # (M_l, k_p, C)
        cos = torch.bmm(img_f, pcd_f.transpose(1, 2))  # (M_l, P_l, k_p)
        sim = 0.5 * (cos + 1.0)
        sim = torch.where(pmask[:, None, :], sim, torch.full_like(sim, -1.0))
        mutual = mutual_topk_mask(sim, k, largest=True, valid_cols=pmask)
        keep = mutual & (sim > threshold) & pmask[:, None, :]
        m, i, j = torch.nonzero(keep, as_tuple=True)
        pix_all.append(pix[m, i])
        pt_all.append(pts[m, j])
    dev = img_feats_f.device
    if not pix_all:
        z = torch.zeros(0, dtype=torch.int64, device=dev)
        return {
            "corr_pixel": z,
            "corr_uv": torch.zeros(0, 2, dtype=torch.int64, device=dev),
            "corr_point_idx": z.clone(),
            "corr_scores": torch.zeros(0, device=dev),
        }
    pix, pt = torch.cat(pix_all), torch.cat(pt_all)
    key = torch.unique(pix * (N + 1) + pt)
    pix, pt = key // (N + 1), key % (N + 1)
    scores = (_unit(img_rows, img_den, pix) * _unit(pcd_rows, pcd_den, pt)).sum(-1)
    return {
        "corr_pixel": pix,
        "corr_uv": torch.stack([pix % W, pix // W], dim=1),
        "corr_point_idx": pt,
        "corr_scores": scores,
    }


def _denominator(rows: torch.Tensor) -> torch.Tensor:
    """(R, C) -> (R, 1): ``F.normalize(rows, dim=1)``'s divisor, max(||row||, 1e-12)."""
    return rows.norm(2, 1, keepdim=True).clamp_min(1e-12)


def _unit(rows: torch.Tensor, den: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``F.normalize(rows, dim=1)[idx]``, only the gathered rows divided: (*idx.shape, C)."""
    return rows[idx] / den[idx]
