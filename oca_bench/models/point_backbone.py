"""KPConv-FPN point backbone of 2D3D-MATR, 4 stages (reference/matr.md §2.3).

Channels with ``init_dim`` = d (paper 64): stage 0 KPConvBlock in->d, KPRes d->2d;
stage 1 strided 2d->2d, 2d->4d, 4d->4d; stage 2 strided 4d->4d, 4d->8d, 8d->8d; stage 3 strided
8d->8d, 8d->16d, 16d->16d (**coarse**, on points[3]). Decoder: knn-interpolate to the finer level,
concatenate the skip, Unary (24d->8d, 12d->4d, 6d->2d), final Linear 2d -> fine_dim (**fine**,
on points[0]). Layer radius r_i = r_0 2^i, sigma_i = sigma_0 2^i (paper r_0 = 0.0625,
sigma_0 = 0.05).

forward(feats (N, C_in), points_list, neighbors_list, subsampling_list, upsampling_list) ->
{"fine": (N_0, fine_dim), "coarse": (N_3, 16 d)}. The lists follow the batch contract
(oca_bench.data.dataset.PyramidCollate): neighbour indices padded with the support size.
"""

from __future__ import annotations

import torch
from torch import nn

from .kpconv import PAD_COORD, KPConvBlock, KPResidualBlock, UnaryBlock, gather_rows, pad_rows

NUM_STAGES = 4


def knn_interpolate(
    s_feats: torch.Tensor,
    q_points: torch.Tensor,
    s_points: torch.Tensor,
    neighbor_indices: torch.Tensor,
    eps: float = 1e-8,
) -> torch.Tensor:
    """Inverse squared-distance interpolation of (Ns, C) features at (Nq, 3) queries.

    ``neighbor_indices`` (Nq, k) padded with Ns (padding gets a ~0 weight and zero features).
    """
    nb_points = gather_rows(pad_rows(s_points, PAD_COORD), neighbor_indices)  # (Nq, k, 3)
    sq = ((nb_points - q_points[:, None, :]) ** 2).sum(-1)  # (Nq, k)
    w = 1.0 / (sq + eps)
    w = w / w.sum(-1, keepdim=True)
    nb_feats = gather_rows(pad_rows(s_feats, 0.0), neighbor_indices)  # (Nq, k, C)
    return (w[..., None] * nb_feats).sum(1)


class PointBackbone(nn.Module):
    """KPConv-FPN: fine features on points[0], coarse features on points[3]."""

    def __init__(
        self,
        input_dim: int = 1,
        init_dim: int = 64,
        fine_dim: int = 128,
        init_radius: float = 0.0625,
        init_sigma: float = 0.05,
        kernel_size: int = 15,
    ):
        super().__init__()
        d, r, s, k = int(init_dim), float(init_radius), float(init_sigma), int(kernel_size)
        self.input_dim, self.init_dim, self.fine_dim = int(input_dim), d, int(fine_dim)
        self.coarse_dim = 16 * d
        self.enc1_1 = KPConvBlock(input_dim, d, r, s, k)
        self.enc1_2 = KPResidualBlock(d, 2 * d, r, s, kernel_size=k)
        self.enc2_1 = KPResidualBlock(2 * d, 2 * d, r, s, strided=True, kernel_size=k)
        self.enc2_2 = KPResidualBlock(2 * d, 4 * d, 2 * r, 2 * s, kernel_size=k)
        self.enc2_3 = KPResidualBlock(4 * d, 4 * d, 2 * r, 2 * s, kernel_size=k)
        self.enc3_1 = KPResidualBlock(4 * d, 4 * d, 2 * r, 2 * s, strided=True, kernel_size=k)
        self.enc3_2 = KPResidualBlock(4 * d, 8 * d, 4 * r, 4 * s, kernel_size=k)
        self.enc3_3 = KPResidualBlock(8 * d, 8 * d, 4 * r, 4 * s, kernel_size=k)
        self.enc4_1 = KPResidualBlock(8 * d, 8 * d, 4 * r, 4 * s, strided=True, kernel_size=k)
        self.enc4_2 = KPResidualBlock(8 * d, 16 * d, 8 * r, 8 * s, kernel_size=k)
        self.enc4_3 = KPResidualBlock(16 * d, 16 * d, 8 * r, 8 * s, kernel_size=k)
        self.dec3 = UnaryBlock(24 * d, 8 * d)
        self.dec2 = UnaryBlock(12 * d, 4 * d)
        self.dec1 = UnaryBlock(6 * d, 2 * d)
        self.out_proj = nn.Linear(2 * d, fine_dim)

    def forward(
        self,
        feats: torch.Tensor,
        points_list: list[torch.Tensor],
        neighbors_list: list[torch.Tensor],
        subsampling_list: list[torch.Tensor],
        upsampling_list: list[torch.Tensor],
    ) -> dict[str, torch.Tensor]:
        if len(points_list) != NUM_STAGES or len(neighbors_list) != NUM_STAGES:
            raise ValueError(
                f"PointBackbone needs {NUM_STAGES} pyramid levels, got points_list of "
                f"{len(points_list)} and neighbors_list of {len(neighbors_list)}"
            )
        if len(subsampling_list) != NUM_STAGES - 1 or len(upsampling_list) != NUM_STAGES - 1:
            raise ValueError("PointBackbone: subsampling/upsampling lists need 3 entries each")
        if feats.shape != (points_list[0].shape[0], self.input_dim):
            raise ValueError(
                f"PointBackbone: feats {tuple(feats.shape)} != (N={points_list[0].shape[0]}, "
                f"{self.input_dim})"
            )
        p, nb, sub, up = points_list, neighbors_list, subsampling_list, upsampling_list
        x = self.enc1_1(feats, p[0], p[0], nb[0])
        f1 = self.enc1_2(x, p[0], p[0], nb[0])
        x = self.enc2_1(f1, p[1], p[0], sub[0])
        x = self.enc2_2(x, p[1], p[1], nb[1])
        f2 = self.enc2_3(x, p[1], p[1], nb[1])
        x = self.enc3_1(f2, p[2], p[1], sub[1])
        x = self.enc3_2(x, p[2], p[2], nb[2])
        f3 = self.enc3_3(x, p[2], p[2], nb[2])
        x = self.enc4_1(f3, p[3], p[2], sub[2])
        x = self.enc4_2(x, p[3], p[3], nb[3])
        f4 = self.enc4_3(x, p[3], p[3], nb[3])
        x = knn_interpolate(f4, p[2], p[3], up[2])
        x = self.dec3(torch.cat([x, f3], dim=1))
        x = knn_interpolate(x, p[1], p[2], up[1])
        x = self.dec2(torch.cat([x, f2], dim=1))
        x = knn_interpolate(x, p[0], p[1], up[0])
        x = self.dec1(torch.cat([x, f1], dim=1))
        return {"fine": self.out_proj(x), "coarse": f4}
