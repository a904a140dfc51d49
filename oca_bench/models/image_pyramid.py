"""Multi-scale image patch pyramid after the fusion transformer (docs/reference.md M2.5).

The Gh x Gw image tokens are reshaped to a map; level 0 = that map, level l >= 1 = a stride-2
BasicBlock on level l-1; each level gets its own 1x1 conv. Nodes are the flattened levels
concatenated (level 0 first): 768 + 192 + 48 = 1008 nodes for a 24x32 grid and 3 levels.

forward(img_tokens (Gh*Gw, d), grid_hw) -> {"img_feats_c": (N_img_nodes, d),
"img_levels": [(1, d, Gh/2^l, Gw/2^l)], "img_level_offsets": [int],
"img_node_level": (N_img_nodes,)}
"""

from __future__ import annotations

import torch
from torch import nn

from oca_bench.models.image_backbone import BasicBlock


def level_grids(grid_hw: tuple[int, int], num_levels: int) -> list[tuple[int, int]]:
    """[(Gh, Gw), (Gh/2, Gw/2), ...]; raises when a level does not divide evenly."""
    gh, gw = int(grid_hw[0]), int(grid_hw[1])
    div = 2 ** (num_levels - 1)
    if gh % div or gw % div:
        raise ValueError(
            f"coarse grid {gh}x{gw} must be divisible by 2^(num_levels-1) = {div} "
            f"for a {num_levels}-level image pyramid"
        )
    return [(gh // 2**lvl, gw // 2**lvl) for lvl in range(num_levels)]


class ImagePyramid(nn.Module):
    def __init__(self, dim: int = 256, num_levels: int = 3):
        super().__init__()
        if num_levels < 1:
            raise ValueError(f"ImagePyramid: num_levels must be >= 1, got {num_levels}")
        self.dim, self.num_levels = int(dim), int(num_levels)
        self.down = nn.ModuleList([BasicBlock(dim, dim, stride=2) for _ in range(num_levels - 1)])
        self.heads = nn.ModuleList([nn.Conv2d(dim, dim, 1) for _ in range(num_levels)])

    def forward(self, img_tokens: torch.Tensor, grid_hw: tuple[int, int]) -> dict:
        grids = level_grids(grid_hw, self.num_levels)
        x = img_tokens.t().reshape(1, self.dim, *grids[0])
        maps = [x]
        for block in self.down:
            x = block(x)
            maps.append(x)
        levels = [head(m) for head, m in zip(self.heads, maps)]
        feats = torch.cat([lv.flatten(2)[0].t() for lv in levels], dim=0)
        sizes = [gh * gw for gh, gw in grids]
        offsets = [sum(sizes[:i]) for i in range(len(sizes))]
        node_level = torch.repeat_interleave(
            torch.arange(len(sizes), device=feats.device), torch.tensor(sizes, device=feats.device)
        )
        return {
            "img_feats_c": feats,
            "img_levels": levels,
            "img_level_offsets": offsets,
            "img_node_level": node_level,
        }
