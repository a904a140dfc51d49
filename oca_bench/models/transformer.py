"""Cross-modal fusion transformer of 2D3D-MATR (docs/reference.md M2.4).

- Fourier positional embedding: [x, then sin(2^f x), cos(2^f x) per f = 0..9] (no pi, by frequency);
  2D: the normalised (row, col) grid in [0, 1] (42 dims); 3D: node xyz minus their mean (63 dims);
  each followed by a Linear to the model width and added once to the in-projected tokens.
- ``TransformerLayer`` (post-norm): multi-head attention (Q/K/V linears, softmax(QK^T/sqrt(d_h)))
  -> Linear + residual + LayerNorm -> FFN (d -> 2d -> ReLU -> d) + residual + LayerNorm.
- Blocks ``[self, cross] x 3``; each block is ONE layer shared by both modalities:
  self: img <- L(img, img), pcd <- L(pcd, pcd); cross: img <- L(img, pcd), pcd <- L(pcd, img_new).
- A shared out-projection Linear(d, d).

``FusionTransformer.forward(img_feats (Gh*Gw, C_img), pcd_feats (Nc, C_pcd), grid_hw (Gh, Gw),
pcd_nodes (Nc, 3)) -> {"img_tokens": (Gh*Gw, d), "pcd_tokens": (Nc, d)}``.
"""

from __future__ import annotations

import torch
from torch import nn


class FourierEmbedding(nn.Module):
    """(..., D) -> (..., D + 2 * D * num_freqs): the input, then per frequency f = 0, 1, ...
    [sin(2^f x_1..D), cos(2^f x_1..D)] (vision3d's order, so imported projections fit)."""

    def __init__(self, num_freqs: int = 10, include_input: bool = True):
        super().__init__()
        self.num_freqs, self.include_input = int(num_freqs), bool(include_input)
        self.register_buffer(
            "freqs", 2.0 ** torch.arange(self.num_freqs, dtype=torch.float32), persistent=False
        )

    def out_dim(self, in_dim: int) -> int:
        return in_dim * (2 * self.num_freqs + int(self.include_input))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = x[..., None, :] * self.freqs.to(x.dtype)[:, None]  # (..., F, D)
        emb = torch.cat([torch.sin(xf), torch.cos(xf)], dim=-1).flatten(-2)  # (..., F * 2D)
        return torch.cat([x, emb], dim=-1) if self.include_input else emb


def grid_coordinates(grid_hw: tuple[int, int], device=None, dtype=torch.float32) -> torch.Tensor:
    """(Gh * Gw, 2) normalised (row, col) in [0, 1] (linspace, inclusive), row-major."""
    gh, gw = grid_hw
    rows = torch.linspace(0.0, 1.0, gh, device=device, dtype=dtype)
    cols = torch.linspace(0.0, 1.0, gw, device=device, dtype=dtype)
    rr, cc = torch.meshgrid(rows, cols, indexing="ij")
    return torch.stack([rr, cc], dim=-1).reshape(-1, 2)


class MultiHeadAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"MultiHeadAttention: dim {dim} not divisible by {num_heads} heads")
        self.dim, self.num_heads = int(dim), int(num_heads)
        self.proj_q = nn.Linear(dim, dim)
        self.proj_k = nn.Linear(dim, dim)
        self.proj_v = nn.Linear(dim, dim)

    def forward(self, q: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """(Nq, d), (Nk, d) -> (Nq, d)."""
        h, dh = self.num_heads, self.dim // self.num_heads
        qh = self.proj_q(q).view(-1, h, dh).transpose(0, 1)  # (h, Nq, dh)
        kh = self.proj_k(kv).view(-1, h, dh).transpose(0, 1)
        vh = self.proj_v(kv).view(-1, h, dh).transpose(0, 1)
        # softmax(q k^T / sqrt(dh)) v written out: the same numbers as scaled_dot_product_attention
        # on these 3-D inputs (its math path), without its NaN-safe softmax passes: ~1.6x faster
        # forward + backward on CPU at these sizes
        att = torch.softmax(torch.bmm(qh, kh.transpose(1, 2)) * dh**-0.5, dim=-1)
        return torch.bmm(att, vh).transpose(0, 1).reshape(-1, self.dim)


class TransformerLayer(nn.Module):
    """Post-norm attention layer + 2x ReLU FFN, no dropout."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.attention = MultiHeadAttention(dim, num_heads)
        self.attn_out = nn.Linear(dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        x = self.norm1(x + self.attn_out(self.attention(x, memory)))
        return self.norm2(x + self.ffn(x))


class FusionTransformer(nn.Module):
    """In-projections, Fourier embeddings, shared-weight [self, cross] blocks, shared out-proj."""

    def __init__(
        self,
        img_in_dim: int = 512,
        pcd_in_dim: int = 1024,
        dim: int = 256,
        num_heads: int = 4,
        blocks: tuple[str, ...] | list[str] = ("self", "cross") * 3,
        num_freqs: int = 10,
    ):
        super().__init__()
        for b in blocks:
            if b not in ("self", "cross"):
                raise ValueError(f"FusionTransformer: block type {b!r} not in ('self', 'cross')")
        self.blocks = list(blocks)
        self.dim = int(dim)
        self.img_in_proj = nn.Linear(img_in_dim, dim)
        self.pcd_in_proj = nn.Linear(pcd_in_dim, dim)
        self.embedding = FourierEmbedding(num_freqs)
        self.img_pos_proj = nn.Linear(self.embedding.out_dim(2), dim)
        self.pcd_pos_proj = nn.Linear(self.embedding.out_dim(3), dim)
        self.layers = nn.ModuleList([TransformerLayer(dim, num_heads) for _ in self.blocks])
        self.out_proj = nn.Linear(dim, dim)

    def forward(
        self,
        img_feats: torch.Tensor,
        pcd_feats: torch.Tensor,
        grid_hw: tuple[int, int],
        pcd_nodes: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        if img_feats.shape[0] != grid_hw[0] * grid_hw[1]:
            raise ValueError(
                f"FusionTransformer: {img_feats.shape[0]} image tokens for grid {tuple(grid_hw)}"
            )
        grid = grid_coordinates(grid_hw, device=img_feats.device, dtype=img_feats.dtype)
        img = self.img_in_proj(img_feats) + self.img_pos_proj(self.embedding(grid))
        centred = pcd_nodes - pcd_nodes.mean(dim=0, keepdim=True)
        pcd = self.pcd_in_proj(pcd_feats) + self.pcd_pos_proj(self.embedding(centred))
        for kind, layer in zip(self.blocks, self.layers):
            if kind == "self":
                img, pcd = layer(img, img), layer(pcd, pcd)
            else:
                img = layer(img, pcd)
                pcd = layer(pcd, img)
        return {"img_tokens": self.out_proj(img), "pcd_tokens": self.out_proj(pcd)}
