"""Losses: the circle losses of 2D3D-MATR (docs/reference.md M3) and two fine-loss options.

``circle_loss(D, pos, neg, ...)`` (vision3d's weighted circle loss), for a distance matrix D:
    wp = relu(D - O_p) * pos_scales on positives, 0 elsewhere; wn = relu(O_n - D) on negatives,
    0 elsewhere (both detached)
    row_pos = logsumexp_j(gamma (D - Delta_p) wp); row_neg = logsumexp_j(gamma (Delta_n - D) wn)
    row = softplus(row_pos + row_neg) / gamma   (the same per column)
    loss = (mean over rows with >= 1 positive and >= 1 negative + the same over columns) / 2
(the logsumexp runs over all entries, so non-positive entries each add exp(0) = 1, as in
vision3d). A side without any such row contributes 0.

``CoarseCircleLoss``: D = the coarse distance (N_img_nodes, Nc) over all nodes; positives: GT
node pairs with min overlap > 0.3 (scale sqrt(min overlap)); negatives: max overlap < 0.2, where
non-GT pairs have overlap 0. ``matr_overlap_bug=True`` reproduces the released code, which fills
the "max overlap" matrix with the min overlaps. gamma = 40, O_p = Delta_p = 0.1,
O_n = Delta_n = 1.4. ``kind="infonce"``: the same masks under ``info_nce`` on -D / temperature.

``FineCircleLoss``: at most 256 of the batch's GT pixel-point pairs; S x S positives: 3D < 0.0375 m
and 2D < 8 px; negatives: 3D > 0.1 m or 2D > 12 px (pixel 3D from the depth, point 3D from the GT
pose; pixel 2D integer, point 2D its float projection); D = squared distance of the normalised
fine features; gamma = 24.

``FineCircleLoss(kind="infonce")``: the same pairs under a symmetric multi-positive InfoNCE
(``info_nce``) on cos / temperature instead of the circle loss.

``FinePatchLoss`` (``MatrLoss(fine_patches={...})``, not MATR's): the fine loss over GT patch pairs,
every patch pixel against every patch point, i.e. the task fine matching solves at test time
(scale=cpu uses it: MATR's image-wide pairs did not teach local fine features within the CPU
budget).

``MatrLoss(out, batch) -> {"loss", "coarse_loss", "fine_loss", "fine_recall"}`` (weights 1, 1).
Random subsets (GT pairs, patch pairs) are drawn from ``out["generator"]`` when the skeleton
was given one (:mod:`oca_bench.util.determinism`), else from torch's global RNG.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from oca_bench.models.kpconv import gather_rows
from oca_bench.util.determinism import randperm


def circle_loss(
    dist: torch.Tensor,
    pos_mask: torch.Tensor,
    neg_mask: torch.Tensor,
    log_scale: float,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
    pos_optimal: float = 0.1,
    neg_optimal: float = 1.4,
    pos_scales: torch.Tensor | None = None,
) -> torch.Tensor:
    """Weighted circle loss on an (..., N, M) distance matrix with bool masks -> scalar (rows and
    columns of every matrix in the batch pooled)."""
    pos_w = torch.relu(dist - pos_optimal) * pos_mask
    if pos_scales is not None:
        pos_w = pos_w * pos_scales
    neg_w = torch.relu(neg_optimal - dist) * neg_mask
    pos_w, neg_w = pos_w.detach(), neg_w.detach()
    pos_logits = log_scale * (dist - pos_margin) * pos_w
    neg_logits = log_scale * (neg_margin - dist) * neg_w
    total = dist.sum() * 0.0
    terms = []
    for dim in (-1, -2):  # rows, then columns (of every matrix of a batch)
        valid = (pos_mask.sum(dim) > 0) & (neg_mask.sum(dim) > 0)
        if bool(valid.any()):
            lse = torch.logsumexp(pos_logits, dim=dim) + torch.logsumexp(neg_logits, dim=dim)
            terms.append((F.softplus(lse) / log_scale)[valid].mean())
        else:
            terms.append(total)
    return (terms[0] + terms[1]) / 2 + total


EXP_FLOOR = -87.0  # exp() of anything below is < 1.7e-38: denormal or 0, and ~5-10x slower


class _MaskedLogSumExp(torch.autograd.Function):
    """``torch.logsumexp`` (the same steps: amax, infinite maxes set to 0, sum of exp, log, add)
    with the exponent clamped at ``EXP_FLOOR``: masked (-inf) entries then cost a fast exp of
    1.6e-38 instead of a slow exp of 0. A row with a finite max sums at least exp(0) = 1, so
    the clamped terms vanish in its rounding (the same result); a row of -inf only gets ~-84
    instead of -inf (info_nce leaves such rows out). Backward as torch's: grad * exp(x -
    result), clamped the same way: entries far below the row's sum get 1.6e-38 * grad instead
    of 0 (masked entries, whose gradient masked_fill zeroes anyway)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, dim: int) -> torch.Tensor:
        maxes = x.amax(dim, keepdim=True)
        maxes.masked_fill_(maxes.abs() == float("inf"), 0.0)
        out = (x - maxes).clamp_(min=EXP_FLOOR).exp_().sum(dim, keepdim=True)
        out = out.log_().add_(maxes)
        ctx.save_for_backward(x, out)
        ctx.dim = dim
        return out.squeeze(dim)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, out = ctx.saved_tensors
        return grad.unsqueeze(ctx.dim) * (x - out).clamp_(min=EXP_FLOOR).exp_(), None


def masked_logsumexp(x: torch.Tensor, dim: int) -> torch.Tensor:
    """logsumexp over ``dim`` of logits with -inf for masked entries (``_MaskedLogSumExp``)."""
    return _MaskedLogSumExp.apply(x, dim)


def map_rows(feats: torch.Tensor) -> torch.Tensor:
    """(1, C, H, W) map -> (H W, C) rows (row v * W + u), as ``image_backbone.pixel_rows``
    but without its ``[0]``: a view whose backward is a view too, where ``[0]``'s backward
    zero-fills and copies a whole (1, C, H, W) gradient (~2-3 ms a scale=cpu step)."""
    if feats.shape[0] != 1:
        raise ValueError(f"map_rows: a (1, C, H, W) map, got {tuple(feats.shape)}")
    return feats.permute(0, 2, 3, 1).reshape(-1, feats.shape[1])


def any_along(mask: torch.Tensor, dim: int) -> torch.Tensor:
    """``mask.any(dim)`` of a bool tensor as a byte max (~2.5x faster on CPU, the same result)."""
    if mask.shape[dim] == 0:  # amax refuses an empty reduction; any of nothing is False
        return mask.any(dim)
    return mask.view(torch.uint8).amax(dim) > 0


def info_nce(logits: torch.Tensor, pos_mask: torch.Tensor, neg_mask: torch.Tensor) -> torch.Tensor:
    """Symmetric multi-positive InfoNCE on (..., N, M) logits: per row (and per column) with >= 1
    positive, -log(sum_pos exp / sum_(pos | neg) exp); entries neither positive nor negative are
    left out. The mean over rows and the mean over columns are averaged -> scalar."""
    inf = torch.tensor(float("-inf"), dtype=logits.dtype, device=logits.device)
    masked = torch.where(pos_mask | neg_mask, logits, inf)  # = masked_fill(~keep, -inf)
    pos_only = torch.where(pos_mask, logits, inf)
    total = logits.sum() * 0.0
    terms = []
    for dim in (-1, -2):  # rows, then columns (of every matrix of a batch)
        valid = any_along(pos_mask, dim) & any_along(neg_mask, dim)
        if bool(valid.any()):
            row = masked_logsumexp(masked, dim) - masked_logsumexp(pos_only, dim)
            terms.append(row[valid].mean())
        else:
            terms.append(total)
    return (terms[0] + terms[1]) / 2 + total


KINDS = ("circle", "infonce")


def check_kind(owner: str, kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"{owner}: kind must be 'circle' or 'infonce', got {kind!r}")
    return kind


def pixel_point_masks(
    u, v, z, points_cam, K, pos_3d, pos_2d, neg_3d, neg_2d, has_z=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Positive / negative masks (..., P, k) of pixels (..., P) (float u, v, depth z) against
    camera-frame points (..., k, 3): positive if 3D < pos_3d and 2D < pos_2d, negative if
    3D > neg_3d or 2D > neg_2d (pixel 3D back-projected with z, point 2D its projection).
    ``has_z`` (..., P): pixels without depth get no positives and only the 2D negative test."""
    p3 = torch.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
    q2 = points_cam[..., :2] / points_cam[..., 2:3].clamp(min=1e-6)
    q2 = q2 * torch.stack([K[0, 0], K[1, 1]]) + torch.stack([K[0, 2], K[1, 2]])
    d3 = torch.cdist(p3, points_cam)
    d2 = torch.cdist(torch.stack([u, v], -1), q2)
    near_3d, far_3d = d3 < pos_3d, d3 > neg_3d
    if has_z is not None:
        near_3d, far_3d = near_3d & has_z[..., None], far_3d & has_z[..., None]
    return near_3d & (d2 < pos_2d), far_3d | (d2 > neg_2d)


class CoarseCircleLoss(nn.Module):
    def __init__(
        self,
        positive_overlap: float = 0.3,
        negative_overlap: float = 0.2,
        log_scale: float = 40.0,
        pos_margin: float = 0.1,
        neg_margin: float = 1.4,
        matr_overlap_bug: bool = False,
        kind: str = "circle",
        temperature: float = 0.1,
    ):
        super().__init__()
        self.kind, self.temperature = check_kind("CoarseCircleLoss", kind), float(temperature)
        self.positive_overlap, self.negative_overlap = positive_overlap, negative_overlap
        self.log_scale, self.pos_margin, self.neg_margin = log_scale, pos_margin, neg_margin
        self.matr_overlap_bug = bool(matr_overlap_bug)

    def forward(
        self,
        dist: torch.Tensor,
        gt_img: torch.Tensor,
        gt_pcd: torch.Tensor,
        overlap_min: torch.Tensor,
        overlap_max: torch.Tensor,
    ) -> torch.Tensor:
        """dist (Ni, Nc); GT node pairs (G,) with overlaps (G,) -> scalar."""
        omin = torch.zeros_like(dist.detach())
        omin[gt_img, gt_pcd] = overlap_min.to(dist.dtype)
        omax = torch.zeros_like(omin)
        omax[gt_img, gt_pcd] = (overlap_min if self.matr_overlap_bug else overlap_max).to(
            dist.dtype
        )
        pos = omin > self.positive_overlap
        neg = omax < self.negative_overlap
        if self.kind == "infonce":  # logits -distance / T (pairs in neither set left out)
            return info_nce(-dist / self.temperature, pos, neg)
        return circle_loss(
            dist,
            pos,
            neg,
            self.log_scale,
            self.pos_margin,
            self.neg_margin,
            self.pos_margin,
            self.neg_margin,
            pos_scales=torch.sqrt(omin),
        )


class _FineContrast(nn.Module):
    """What the fine losses share: radii, the loss kind and its constants, the loss on cosines."""

    def __init__(
        self,
        positive_radius_3d,
        negative_radius_3d,
        positive_radius_2d,
        negative_radius_2d,
        log_scale,
        pos_margin,
        neg_margin,
        kind,
        temperature,
    ):
        super().__init__()
        self.kind, self.temperature = check_kind(type(self).__name__, kind), float(temperature)
        self.pos_3d, self.neg_3d = positive_radius_3d, negative_radius_3d
        self.pos_2d, self.neg_2d = positive_radius_2d, negative_radius_2d
        self.log_scale, self.pos_margin, self.neg_margin = log_scale, pos_margin, neg_margin

    def masks(self, u, v, z, points_cam, K, has_z=None):
        r = self.pos_3d, self.pos_2d, self.neg_3d, self.neg_2d
        return pixel_point_masks(u, v, z, points_cam, K, *r, has_z=has_z)

    def contrast(self, cos: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor) -> torch.Tensor:
        """InfoNCE on cos / T, or the fine circle loss on squared distances 2 - 2 cos."""
        if self.kind == "infonce":
            return info_nce(cos / self.temperature, pos, neg)
        m = self.pos_margin, self.neg_margin
        return circle_loss(torch.clamp(2.0 - 2.0 * cos, min=0.0), pos, neg, self.log_scale, *m, *m)


class FineCircleLoss(_FineContrast):
    def __init__(
        self,
        max_correspondences: int = 256,
        positive_radius_3d: float = 0.0375,
        negative_radius_3d: float = 0.1,
        positive_radius_2d: float = 8.0,
        negative_radius_2d: float = 12.0,
        log_scale: float = 24.0,
        pos_margin: float = 0.1,
        neg_margin: float = 1.4,
        kind: str = "circle",
        temperature: float = 0.1,
    ):
        super().__init__(
            positive_radius_3d,
            negative_radius_3d,
            positive_radius_2d,
            negative_radius_2d,
            log_scale,
            pos_margin,
            neg_margin,
            kind,
            temperature,
        )
        self.max_correspondences = int(max_correspondences)

    def forward(
        self,
        img_feats_f: torch.Tensor,
        pcd_feats_f: torch.Tensor,
        gt_corr_uv: torch.Tensor,
        gt_corr_idx: torch.Tensor,
        depth_m: torch.Tensor,
        K: torch.Tensor,
        points: torch.Tensor,
        T_cam_cloud: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(1, C, H, W), (N, C), (G, 2) (u, v), (G,) -> (loss, recall) scalars; the subset of
        GT pairs is drawn from ``generator`` (None: torch's global RNG)."""
        S = gt_corr_uv.shape[0]
        if S == 0:
            zero = img_feats_f.sum() * 0.0 + pcd_feats_f.sum() * 0.0
            return zero, zero.detach()
        if S > self.max_correspondences:
            sel = randperm(S, gt_corr_uv.device, generator)[: self.max_correspondences]
            gt_corr_uv, gt_corr_idx = gt_corr_uv[sel], gt_corr_idx[sel]
        u, v = gt_corr_uv[:, 0].long(), gt_corr_uv[:, 1].long()
        H, W = depth_m.shape[-2:]
        z = depth_m.reshape(H, W)[v, u].to(points.dtype)
        pts = points[gt_corr_idx] @ T_cam_cloud[:3, :3].t() + T_cam_cloud[:3, 3]
        pos, neg = self.masks(u.to(points.dtype), v.to(points.dtype), z, pts, K)
        f_img = F.normalize(img_feats_f[0][:, v, u].t(), dim=1)  # (S, C)
        f_pcd = F.normalize(pcd_feats_f[gt_corr_idx], dim=1)
        cos = f_img @ f_pcd.t()
        loss = self.contrast(cos, pos, neg)
        with torch.no_grad():
            nearest = torch.clamp(2.0 - 2.0 * cos, min=0.0).argmin(dim=1)  # nearest feature
            recall = pos[torch.arange(len(nearest), device=cos.device), nearest].float().mean()
        return loss, recall


class FinePatchLoss(_FineContrast):
    """The fine loss over GT patch pairs: the task fine matching solves at test time.

    Up to ``max_patches`` GT node pairs (level-0 image node, point node, min overlap >
    ``min_overlap``) are drawn; inside each, every patch pixel against every patch point:
    positive if 3D < ``positive_radius_3d`` and 2D < ``positive_radius_2d`` (pixel 3D from the
    depth; pixels without depth have no positives), negative if 2D > ``negative_radius_2d`` or
    (with depth) 3D > ``negative_radius_3d``; padding points are neither. ``kind`` "infonce"
    (logits cos / ``temperature``) or "circle" (the fine circle loss, squared distances) over the
    (M, P, k) batch. Recall: points with a positive whose most similar pixel is one.
    Not MATR's loss (which draws 256 image-wide GT pairs); an option for short schedules.
    """

    def __init__(
        self,
        max_patches: int = 32,
        min_overlap: float = 0.3,
        positive_radius_3d: float = 0.0375,
        negative_radius_3d: float = 0.1,
        positive_radius_2d: float = 8.0,
        negative_radius_2d: float = 12.0,
        kind: str = "infonce",
        temperature: float = 0.1,
        log_scale: float = 24.0,
        pos_margin: float = 0.1,
        neg_margin: float = 1.4,
    ):
        super().__init__(
            positive_radius_3d,
            negative_radius_3d,
            positive_radius_2d,
            negative_radius_2d,
            log_scale,
            pos_margin,
            neg_margin,
            kind,
            temperature,
        )
        self.max_patches, self.min_overlap = int(max_patches), float(min_overlap)

    def forward(self, out: dict, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Skeleton output (fine features, patches, GT node pairs, optional "generator" for the
        patch subset) and batch (depth_m, K, points, T_cam_cloud) -> (loss, recall) scalars."""
        img_feats_f, pcd_feats_f = out["img_feats_f"], out["pcd_feats_f"]
        depth_m, K, points, T = batch["depth_m"], batch["K"], batch["points"], batch["T_cam_cloud"]
        patches0 = out["img_patches"][0]  # (N0, P) flat pixel ids of the level-0 image nodes
        gi, gp = out["gt_node_img"], out["gt_node_pcd"]
        sel = (gi < patches0.shape[0]) & (out["gt_node_overlap_min"] > self.min_overlap)
        gi, gp = gi[sel], gp[sel]
        if len(gi) == 0:  # a zero that still reaches both feature maps
            zero = img_feats_f.sum() * 0.0 + pcd_feats_f.sum() * 0.0
            return zero, zero.detach()
        if len(gi) > self.max_patches:
            pick = randperm(len(gi), gi.device, out.get("generator"))[: self.max_patches]
            gi, gp = gi[pick], gp[pick]
        C, H, W = img_feats_f.shape[1:]
        N = pcd_feats_f.shape[0]
        pix = patches0[gi]  # (M, P)
        pts = out["pcd_patch_idx"][gp]  # (M, k), padding N
        pmask = out["pcd_patch_mask"][gp]
        ptc = pts.clamp(max=N - 1)
        # rows gathered by index_select (backward: index_add, not index_put's accumulate) from
        # the (H W, C) pixel-major view of the map (a view of a channels-last map, no copy)
        f_img = F.normalize(gather_rows(map_rows(img_feats_f), pix), dim=-1)  # (M, P, C)
        f_pcd = F.normalize(gather_rows(pcd_feats_f, ptc), dim=-1)  # (M, k, C)
        cos = f_img @ f_pcd.transpose(1, 2)  # (M, P, k)
        with torch.no_grad():
            u, v = (pix % W).to(points.dtype), (pix // W).to(points.dtype)
            z = depth_m.reshape(H * W)[pix].to(points.dtype)
            q = points[ptc] @ T[:3, :3].t() + T[:3, 3]  # (M, k, 3) camera frame
            pos, neg = self.masks(u, v, z, q, K, has_z=z > 0)
            pm = pmask[:, None, :]
            pos, neg = pos & pm, neg & pm
        loss = self.contrast(cos, pos, neg)
        with torch.no_grad():
            has_pos = any_along(pos, 1)  # (M, k) points with a positive pixel
            # (M, k) most similar pixel (padding points have no positive: not counted)
            best = cos.detach().transpose(1, 2).contiguous().argmax(2)
            hit = torch.gather(pos, 1, best[:, None, :])[:, 0]
            recall = hit[has_pos].float().mean() if bool(has_pos.any()) else loss.new_zeros(())
        return loss, recall


class MatrLoss(nn.Module):
    """coarse_weight * CoarseCircleLoss + fine_weight * FineCircleLoss."""

    def __init__(
        self,
        coarse_weight: float = 1.0,
        fine_weight: float = 1.0,
        coarse: dict | None = None,
        fine: dict | None = None,
        fine_patches: dict | None = None,
    ):
        super().__init__()
        self.coarse_weight, self.fine_weight = float(coarse_weight), float(fine_weight)
        self.coarse = CoarseCircleLoss(**(coarse or {}))
        self.fine = FineCircleLoss(**(fine or {}))
        # fine_patches given: the fine term is FinePatchLoss instead (radii shared with ``fine``)
        self.fine_patches = None
        if not self.uses_gt_correspondences(fine_patches):
            radii = {k: v for k, v in (fine or {}).items() if k.endswith(("_3d", "_2d"))}
            self.fine_patches = FinePatchLoss(**{**radii, **fine_patches})

    @staticmethod
    def uses_gt_correspondences(fine_patches: dict | None) -> bool:
        """Whether the fine term reads the batch's GT pixel-point pairs (``gt_corr_uv``,
        ``gt_corr_idx``): MATR's image-wide loss does, the patch loss does not."""
        return not fine_patches

    def forward(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        if "gt_node_img" not in out:
            raise KeyError("MatrLoss: out has no GT node pairs; run the skeleton with compute_gt")
        coarse = self.coarse(
            out["coarse_dist"],
            out["gt_node_img"],
            out["gt_node_pcd"],
            out["gt_node_overlap_min"],
            out["gt_node_overlap_max"],
        )
        if self.fine_patches is not None:
            fine, recall = self.fine_patches(out, batch)
        else:
            fine, recall = self.fine(
                out["img_feats_f"],
                out["pcd_feats_f"],
                batch["gt_corr_uv"],
                batch["gt_corr_idx"],
                batch["depth_m"],
                batch["K"],
                batch["points"],
                batch["T_cam_cloud"],
                generator=out.get("generator"),
            )
        loss = self.coarse_weight * coarse + self.fine_weight * fine
        return {"loss": loss, "coarse_loss": coarse, "fine_loss": fine, "fine_recall": recall}
