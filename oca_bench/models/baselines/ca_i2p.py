"""CA-I2P (Cheng et al., ICCV 2025) on the 2D3D-MATR skeleton: CAA (IME + CMCF) and GOS.

No code is public; this follows the arXiv abstract, two paper notes and the ICCV'25 poster as
summarised in `docs/reference.md` B3, with RobustNet's ISW filling CMCF's gaps.

- IME, image side (``ImageChannelEnhance``, triplet attention): three gates on F_I (1, C, H, W),
  each Z-pools (channel-max and channel-mean) over one axis (C, H or W), applies a k x k conv
  (2 -> 1), BatchNorm and a sigmoid and rescales F_I; F'_I = mean of the 3 branches;
  F_I <- alpha F_I + beta F'_I (learnable). Applied to every pyramid level with shared weights.
- IME, point side (``PointSelfAttention``): Q, K, V = Linear(C -> C); A = softmax(s Q K^T / sqrt C)
  (N x N, s learnable); F_P <- alpha' F_P + beta' A V.
- CMCF (``ChannelFilter``): instance-normalise each modality per channel over its nodes,
  V_I = F^_I F^_I^T / N_I, V_P = F^_P F^_P^T / N_P (C x C); variance across the two modalities
  ((V_I - V_P) / 2)^2; mask M = its strict upper triangle's top tercile (computed per sample, no
  gradient); L_f = mean over M of |V_I| + mean over M of |V_P| (selective whitening).
  Fusion F <- F + IN(F) * w, w (C,) learnable, zero at init.
- GOS (``gos_match``): entropic optimal transport on cost 1 - S (S = cosine of the normalised
  image and point nodes, valid nodes only), uniform marginals, ``iters`` log-domain Sinkhorn
  iterations at temperature eps; the mutual-argmax pairs of T* (one-to-one), ranked by T*;
  replaces MATR's mutual top-k at test time. ``min_correspondences`` > 0 tops them up with the
  largest remaining entries of T* to that many pairs (the reference's "fall back to the top-96
  entries of T*"; off by default because it brings back many-to-one pairs, which GOS is meant
  to remove). Scores = N_img * T* (a soft-assignment probability, higher = better).

Losses: lambda_1 L_f (``cmcf_weight``) on top of MATR's coarse and fine circle losses.

Guesses (all flagged, none stated by the authors): k = 7 (Triplet Attention's), repeats X = 1,
alpha = beta = 1 and s = 1 at init, one head in the point attention, the tercile mask instead of
ISW's 1-D k-means, the zero-initialised fusion weight, eps = 0.1, lambda_1 = 1, no top-up,
and CMCF on all nodes (no validity masks, as MATR's transformer). GOS acts at selection time
only; the coarse loss is MATR's.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from oca_bench.models.baselines.base import BaselineAdapter, register_adapter
from oca_bench.models.baselines.common import instance_norm_channels, merge_levels, split_levels


class _ZPoolGate(nn.Module):
    """(1, A, B, D) -> x * sigmoid(BN(conv([max_A x, mean_A x]))) (pooling over dim 1)."""

    def __init__(self, kernel: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel, padding=kernel // 2, bias=False)
        self.bn = nn.BatchNorm2d(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.amax(dim=1, keepdim=True), x.mean(dim=1, keepdim=True)], dim=1)
        y = self.conv(pooled)
        if self.training and y.numel() == 1:  # a 1 x 1 map has no batch statistics
            bn = self.bn
            y = F.batch_norm(
                y, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps
            )
        else:
            y = self.bn(y)
        return x * torch.sigmoid(y)


class ImageChannelEnhance(nn.Module):
    """Triplet attention with a learnable residual: (1, C, H, W) -> (1, C, H, W)."""

    def __init__(self, kernel: int = 7) -> None:
        super().__init__()
        self.gate_c, self.gate_h, self.gate_w = (_ZPoolGate(kernel) for _ in range(3))
        self.alpha = nn.Parameter(torch.tensor(1.0))
        self.beta = nn.Parameter(torch.tensor(1.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b_c = self.gate_c(x)  # pool over C -> gate (H, W)
        b_h = self.gate_h(x.permute(0, 2, 1, 3)).permute(0, 2, 1, 3)  # pool over H -> (C, W)
        b_w = self.gate_w(x.permute(0, 3, 2, 1)).permute(0, 3, 2, 1)  # pool over W -> (H, C)
        return self.alpha * x + self.beta * (b_c + b_h + b_w) / 3.0


class PointSelfAttention(nn.Module):
    """(N, C) -> alpha' F + beta' softmax(s Q K^T / sqrt C) V, (N, C)."""

    def __init__(self, dim: int = 256) -> None:
        super().__init__()
        self.q, self.k, self.v = (nn.Linear(dim, dim) for _ in range(3))
        self.scale = nn.Parameter(torch.tensor(1.0))
        self.alpha = nn.Parameter(torch.tensor(1.0))
        self.beta = nn.Parameter(torch.tensor(1.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.scale * (self.q(x) @ self.k(x).t()) / math.sqrt(x.shape[1])
        return self.alpha * x + self.beta * torch.softmax(logits, dim=1) @ self.v(x)


def channel_covariance_mask(v_img: torch.Tensor, v_pcd: torch.Tensor) -> torch.Tensor:
    """(C, C) x 2 -> bool (C, C): strict upper-triangle entries whose cross-modal variance
    ((V_I - V_P) / 2)^2 is in the top tercile (>= its 2/3 quantile). No gradient."""
    with torch.no_grad():
        var = ((v_img - v_pcd) / 2.0) ** 2
        upper = torch.ones_like(var, dtype=torch.bool).triu(diagonal=1)
        thr = torch.quantile(var[upper].float(), 2.0 / 3.0)
        return upper & (var >= thr)


class ChannelFilter(nn.Module):
    """CMCF: forward(img (Ni, C), pcd (Nc, C)) -> dict img, pcd (fused), loss (), mask (C, C)."""

    def __init__(self, dim: int = 256) -> None:
        super().__init__()
        self.w_img = nn.Parameter(torch.zeros(dim))
        self.w_pcd = nn.Parameter(torch.zeros(dim))

    def forward(self, img: torch.Tensor, pcd: torch.Tensor) -> dict:
        if img.shape[0] < 2 or pcd.shape[0] < 2:
            raise ValueError(
                f"ChannelFilter needs >= 2 nodes per modality: {img.shape}, {pcd.shape}"
            )
        f_i, f_p = instance_norm_channels(img.t()), instance_norm_channels(pcd.t())  # (C, n)
        v_i, v_p = f_i @ f_i.t() / f_i.shape[1], f_p @ f_p.t() / f_p.shape[1]
        mask = channel_covariance_mask(v_i, v_p)
        n_sel = mask.sum().clamp(min=1)
        loss = (v_i.abs() * mask).sum() / n_sel + (v_p.abs() * mask).sum() / n_sel
        return {
            "img": img + f_i.t() * self.w_img,
            "pcd": pcd + f_p.t() * self.w_pcd,
            "loss": loss,
            "mask": mask,
        }


def log_sinkhorn(log_k: torch.Tensor, iters: int) -> torch.Tensor:
    """Entropic OT with uniform marginals 1/n, 1/m: (n, m) log-kernel -> (n, m) log-plan.

    Alternate row/column scalings in the log domain; after the last (column) step the column
    sums are exactly 1/m, the row sums approach 1/n as ``iters`` grows.
    """
    n, m = log_k.shape
    log_a = torch.full((n,), -math.log(n), dtype=log_k.dtype, device=log_k.device)
    log_b = torch.full((m,), -math.log(m), dtype=log_k.dtype, device=log_k.device)
    log_u, log_v = torch.zeros_like(log_a), torch.zeros_like(log_b)
    for _ in range(iters):
        log_u = log_a - torch.logsumexp(log_k + log_v[None, :], dim=1)
        log_v = log_b - torch.logsumexp(log_k + log_u[:, None], dim=0)
    return log_k + log_u[:, None] + log_v[None, :]


def gos_match(
    dist: torch.Tensor,
    img_mask: torch.Tensor,
    pcd_mask: torch.Tensor,
    eps: float = 0.1,
    iters: int = 10,
    min_correspondences: int = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GOS on (Ni, Nc) distances sqrt(2 - 2 cos + 1e-8) -> global (img_idx, pcd_idx, scores)."""
    img_ids = torch.nonzero(img_mask, as_tuple=True)[0]
    pcd_ids = torch.nonzero(pcd_mask, as_tuple=True)[0]
    empty = torch.zeros(0, dtype=torch.long, device=dist.device)
    if img_ids.numel() == 0 or pcd_ids.numel() == 0:
        return empty, empty, dist.new_zeros(0)
    d = dist[img_ids][:, pcd_ids].detach().double()
    cost = torch.clamp(d * d - 1e-8, min=0.0) / 2.0  # = 1 - cos
    plan = log_sinkhorn(-cost / eps, iters).exp()  # (n, m)
    n, m = plan.shape
    row_best = plan.argmax(dim=1)
    col_best = plan.argmax(dim=0)
    rows = torch.nonzero(col_best[row_best] == torch.arange(n, device=dist.device), as_tuple=True)[
        0
    ]
    cols = row_best[rows]
    vals = plan[rows, cols]
    order = torch.argsort(vals, descending=True)
    rows, cols = rows[order], cols[order]
    target = min(int(min_correspondences), n * m)
    if rows.numel() < target:  # top up with the largest remaining entries of T*
        rest = plan.clone()
        rest[rows, cols] = -1.0
        extra = torch.topk(rest.flatten(), target - rows.numel()).indices
        rows = torch.cat([rows, extra // m])
        cols = torch.cat([cols, extra % m])
    scores = (plan[rows, cols] * n).to(dist.dtype)
    return img_ids[rows], pcd_ids[cols], scores


@register_adapter
class CAI2PAdapter(BaselineAdapter):
    """Matr + CAA (ICE/PCE + CMCF) on the coarse features + GOS coarse matching."""

    name = "ca_i2p"
    label = "CA-I2P"
    schedule = "one_stage"

    def __init__(
        self,
        kernel: int = 7,
        repeats: int = 1,
        cmcf_weight: float = 1.0,
        sinkhorn_eps: float = 0.1,
        sinkhorn_iters: int = 10,
        min_correspondences: int = 0,
        **dims,
    ) -> None:
        super().__init__(**dims)
        if repeats < 1 or kernel % 2 != 1:
            raise ValueError(
                f"CAI2PAdapter: repeats >= 1 and odd kernel needed ({repeats}, {kernel})"
            )
        c = self.coarse_dim
        self.ice = nn.ModuleList(ImageChannelEnhance(kernel) for _ in range(repeats))
        self.pce = nn.ModuleList(PointSelfAttention(c) for _ in range(repeats))
        self.cmcf = nn.ModuleList(ChannelFilter(c) for _ in range(repeats))
        self.cmcf_weight = float(cmcf_weight)
        self.sinkhorn_eps, self.sinkhorn_iters = float(sinkhorn_eps), int(sinkhorn_iters)
        self.min_correspondences = int(min_correspondences)

    def coarse_features(self, out: dict) -> dict:
        img, pcd, levels = out["img_feats_c"], out["pcd_feats_c"], out["img_levels"]
        losses = []
        for ice, pce, cmcf in zip(self.ice, self.pce, self.cmcf):
            img = merge_levels([ice(m) for m in split_levels(img, levels)])
            res = cmcf(img, pce(pcd))
            img, pcd = res["img"], res["pcd"]
            losses.append(res["loss"])
        out["img_feats_c"], out["pcd_feats_c"] = img, pcd
        out["ca_i2p/cmcf_loss"] = torch.stack(losses).mean()
        return out

    def coarse_matcher(self, dist, img_mask, pcd_mask, out):
        return gos_match(
            dist,
            img_mask,
            pcd_mask,
            self.sinkhorn_eps,
            self.sinkhorn_iters,
            self.min_correspondences,
        )

    def extra_losses(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        return {"ca_i2p/cmcf": self.cmcf_weight * out["ca_i2p/cmcf_loss"]}
