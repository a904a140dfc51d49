"""Small pieces shared by the baseline adapters (Bridge, CA-I2P, Flow-I2P, LDF-I2P proxy).

- ``split_levels(img_feats_c, img_levels)``: (N_img_nodes, c) concatenated pyramid nodes ->
  list of (1, c, h_l, w_l) maps, using the level shapes of ``out["img_levels"]``.
- ``merge_levels(maps)``: the inverse, list of (1, c, h, w) -> (sum h*w, c).
- ``channel_cov(z)``: (C, n) -> (C, C) channel covariance, torch.cov semantics (centred, 1/(n-1));
  its backward is one product, ``(G + G^T) z_c / (n - 1)`` (:class:`_ChannelCov`).
- ``instance_norm_channels(z)``: (C, n) -> (C, n), each channel to zero mean / unit variance.
- ``count_parameters(module)``: number of trainable parameters.
"""

from __future__ import annotations

import torch
from torch import nn


def split_levels(img_feats_c: torch.Tensor, img_levels: list[torch.Tensor]) -> list[torch.Tensor]:
    """(N_img_nodes, c) nodes -> [(1, c, h_l, w_l)] in the level order of ``img_levels``.

    Node ids are level 0 first, row-major inside each level (the skeleton's flattening).
    """
    if img_feats_c.dim() != 2:
        raise ValueError(
            f"split_levels: img_feats_c must be (N, c), got {tuple(img_feats_c.shape)}"
        )
    sizes = [int(lv.shape[-2] * lv.shape[-1]) for lv in img_levels]
    if sum(sizes) != img_feats_c.shape[0]:
        raise ValueError(
            f"split_levels: {img_feats_c.shape[0]} image nodes but the levels "
            f"{[tuple(lv.shape[-2:]) for lv in img_levels]} hold {sum(sizes)}"
        )
    maps = []
    for chunk, lv in zip(torch.split(img_feats_c, sizes, dim=0), img_levels):
        h, w = int(lv.shape[-2]), int(lv.shape[-1])
        maps.append(chunk.t().reshape(1, chunk.shape[1], h, w))
    return maps


def merge_levels(maps: list[torch.Tensor]) -> torch.Tensor:
    """[(1, c, h_l, w_l)] -> (sum_l h_l w_l, c), level 0 first, row-major."""
    return torch.cat([m.flatten(2)[0].t() for m in maps], dim=0)


class _ChannelCov(torch.autograd.Function):
    """cov = z_c z_c^T / (n - 1), z_c = z - mean_n(z); backward in one (C, C) x (C, n) product.

    d cov = (dz_c z_c^T + z_c dz_c^T) / (n - 1) gives dL/dz_c = (G + G^T) z_c / (n - 1) for the
    upstream gradient G; the centring's own term (minus the row mean of that) vanishes, since
    the rows of z_c sum to zero. Autograd's form takes two products over n, a row mean and a
    subtraction for the same gradient."""

    @staticmethod
    def forward(ctx, z: torch.Tensor) -> torch.Tensor:
        zc = z - z.mean(dim=1, keepdim=True)
        ctx.save_for_backward(zc)
        return zc @ zc.t() / (z.shape[1] - 1)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (zc,) = ctx.saved_tensors
        return ((grad + grad.t()) / (zc.shape[1] - 1)) @ zc


def channel_cov(z: torch.Tensor) -> torch.Tensor:
    """(C, n) samples in columns -> (C, C) covariance (mean-centred, divided by n - 1)."""
    if z.dim() != 2 or z.shape[1] < 2:
        raise ValueError(f"channel_cov needs (C, n) with n >= 2, got {tuple(z.shape)}")
    return _ChannelCov.apply(z)


def instance_norm_channels(z: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """(C, n) -> (C, n): per channel (z - mean) / sqrt(var + eps), biased var (InstanceNorm)."""
    mean = z.mean(dim=1, keepdim=True)
    var = z.var(dim=1, unbiased=False, keepdim=True)
    return (z - mean) / torch.sqrt(var + eps)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters of ``module``."""
    return int(sum(p.numel() for p in module.parameters() if p.requires_grad))
