"""KPConv-FPN point backbone of 2D3D-MATR, 4 stages (docs/reference.md M2.3).

Channels with ``init_dim`` = d (paper 64): stage 0 KPConvBlock in->d, KPRes d->2d;
stage 1 strided 2d->2d, 2d->4d, 4d->4d; stage 2 strided 4d->4d, 4d->8d, 8d->8d; stage 3 strided
8d->8d, 8d->16d, 16d->16d (**coarse**, on points[3]). Decoder: knn-interpolate to the finer level,
concatenate the skip, Unary (24d->8d, 12d->4d, 6d->2d), final Linear 2d -> fine_dim (**fine**,
on points[0]). Layer radius r_i = r_0 2^i, sigma_i = sigma_0 2^i (paper r_0 = 0.0625,
sigma_0 = 0.05). Deviation for speed: the KPConv layers of one radius are built with one randomly
rotated kernel disposition (vision3d draws one per layer), so the kernel influences of a
neighbour list are computed once per forward; layers whose kernel points differ (a loaded
2D3D-MATR checkpoint, ``oca_bench.models.importers``) each get their own, as in vision3d.

forward(feats (N, C_in), points_list, neighbors_list, subsampling_list, upsampling_list) ->
{"fine": (N_0, fine_dim), "coarse": (N_3, 16 d)}. The lists follow the batch contract
(oca_bench.data.collate.PyramidCollate): neighbour indices padded with the support size.
"""

from __future__ import annotations

import torch
from torch import nn

from oca_bench.models.kpconv import KPConv, KPConvBlock, KPResidualBlock, UnaryBlock
from oca_bench.models.point_ops import knn_interpolate

NUM_STAGES = 4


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
        # one kernel disposition per layer radius (the strided block of stage i+1 works at
        # stage i's radius), so layers sharing a neighbour list share their kernel influences
        by_radius: dict[float, torch.Tensor] = {}
        for conv in self.kpconvs():
            kp = by_radius.setdefault(round(conv.radius, 12), conv.kernel_points)
            conv.kernel_points.copy_(kp)

    def kpconvs(self) -> list:
        return [m for m in self.modules() if isinstance(m, KPConv)]

    @staticmethod
    def _conv_of(block) -> KPConv:
        return block.conv if isinstance(block.conv, KPConv) else block.conv.conv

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

        cache: dict[int, list] = {}

        def infl(block, q, s, idx):  # influences shared by the blocks of one neighbour list
            conv = self._conv_of(block)  # ... whose kernel points are equal
            for kp, w in cache.setdefault(id(idx), []):
                if torch.equal(kp, conv.kernel_points):
                    return w
            with torch.no_grad():
                w = conv.influence(q, s, idx)
            cache[id(idx)].append((conv.kernel_points, w))
            return w

        def run(block, x, q, s, idx):  # a non-strided block with the shared influences
            return block(x, q, s, idx, infl(block, q, s, idx))

        x = run(self.enc1_1, feats, p[0], p[0], nb[0])
        f1 = run(self.enc1_2, x, p[0], p[0], nb[0])
        x = self.enc2_1(f1, p[1], p[0], sub[0])
        x = run(self.enc2_2, x, p[1], p[1], nb[1])
        f2 = run(self.enc2_3, x, p[1], p[1], nb[1])
        x = self.enc3_1(f2, p[2], p[1], sub[1])
        x = run(self.enc3_2, x, p[2], p[2], nb[2])
        f3 = run(self.enc3_3, x, p[2], p[2], nb[2])
        x = self.enc4_1(f3, p[3], p[2], sub[2])
        x = run(self.enc4_2, x, p[3], p[3], nb[3])
        f4 = run(self.enc4_3, x, p[3], p[3], nb[3])
        x = knn_interpolate(f4, p[2], p[3], up[2])
        x = self.dec3(torch.cat([x, f3], dim=1))
        x = knn_interpolate(x, p[1], p[2], up[1])
        x = self.dec2(torch.cat([x, f2], dim=1))
        x = knn_interpolate(x, p[0], p[1], up[0])
        x = self.dec1(torch.cat([x, f1], dim=1))
        return {"fine": self.out_proj(x), "coarse": f4}
