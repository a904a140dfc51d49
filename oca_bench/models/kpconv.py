"""Rigid KPConv (docs/reference.md M2.3, M7); its neighbour operations: models/point_ops.py.

For a query q with support neighbours s_h (index ``N_s`` = padding, placed at 1e6):
    w_hk = max(0, 1 - ||(s_h - q) - k_k|| / sigma)
    out(q) = (sum_k W_k^T sum_h w_hk f_h) / max(1, #{h : sum(f_h) > 0}) + bias
with 15 kernel points (one fixed at the centre) scaled by the layer radius.

Blocks (vision3d): ``KPConvBlock`` = KPConv -> GroupNorm -> LeakyReLU(0.2);
``KPResidualBlock(cin, cout)`` = unary(cin -> cout/4) -> KPConvBlock(cout/4) -> unary(cout/4 ->
cout, no act) + shortcut (max-pool over the neighbours if strided, then unary(cin -> cout, no act)
if cin != cout) -> LeakyReLU. Point features are (N, C); GroupNorm runs over all N points.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch
from torch import nn

from oca_bench.models import point_ops
from oca_bench.models.image_backbone import LEAKY_SLOPE, num_groups
from oca_bench.models.point_ops import gather_rows as gather_rows  # re-exported (losses.py)
from oca_bench.models.point_ops import max_pool


@lru_cache(maxsize=8)
def kernel_disposition(num_points: int = 15, seed: int = 42, ratio: float = 0.66) -> np.ndarray:
    """(num_points, 3) kernel points in the unit ball: one at the centre, the others spread by a
    repulsion/attraction optimisation (as KPConv's), rescaled so their mean radius is ``ratio``."""
    if num_points < 2:
        raise ValueError(f"kernel_disposition: need >= 2 kernel points, got {num_points}")
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(num_points, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    pts *= rng.uniform(0.3, 0.9, size=(num_points, 1))
    pts[0] = 0.0
    step = 0.01
    for _ in range(400):
        diff = pts[:, None, :] - pts[None, :, :]  # (K, K, 3)
        d2 = (diff**2).sum(-1) + np.eye(num_points)
        repulse = (diff / d2[..., None] ** 1.5).sum(1)  # gradient of sum 1/d, negated
        force = repulse - pts  # gravity towards the centre (energy |x|^2 / 2)
        force[0] = 0.0
        norms = np.linalg.norm(force, axis=1, keepdims=True) + 1e-12
        pts += step * force / np.maximum(norms, 1.0)
        r = np.linalg.norm(pts, axis=1, keepdims=True)
        pts = np.where(r > 1.0, pts / np.maximum(r, 1e-12), pts)
    r = np.linalg.norm(pts[1:], axis=1)
    return (pts * (ratio / r.mean())).astype(np.float64)


def make_kernel_points(
    num_points: int, radius: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Kernel points scaled by ``radius``, randomly rotated about z and jittered (N(0, 0.01))."""
    pts = torch.from_numpy(kernel_disposition(num_points)).float()
    theta = float(torch.rand((), generator=generator)) * 2 * math.pi
    c, s = math.cos(theta), math.sin(theta)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pts = pts @ Rz.t()
    noise = torch.randn(pts.shape, generator=generator) * 0.01
    noise[0] = 0.0
    return (pts + noise) * radius


class KPConv(nn.Module):
    """Rigid kernel point convolution.

    forward(s_feats (Ns, Cin), q_points (Nq, 3), s_points (Ns, 3), neighbor_indices (Nq, H) int64
    padded with Ns) -> (Nq, Cout).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        radius: float,
        sigma: float,
        kernel_size: int = 15,
        bias: bool = True,
    ):
        super().__init__()
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.radius, self.sigma, self.kernel_size = float(radius), float(sigma), int(kernel_size)
        self.weights = nn.Parameter(torch.empty(kernel_size, in_channels, out_channels))
        nn.init.kaiming_uniform_(self.weights, a=math.sqrt(5))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        self.register_buffer("kernel_points", make_kernel_points(kernel_size, radius))

    def forward(
        self,
        s_feats: torch.Tensor,
        q_points: torch.Tensor,
        s_points: torch.Tensor,
        neighbor_indices: torch.Tensor,
        influence: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``influence``: this layer's (Nq, H, K) ``influence(...)``, when already computed."""
        with torch.no_grad():  # geometry only: no gradient, computed in place
            if influence is None:
                influence = self.influence(q_points, s_points, neighbor_indices)
            w = influence  # (Nq, H, K)
            # neighbours counted in the normalisation: feature sum > 0 (padding never)
            count = point_ops.active_count(s_feats, neighbor_indices)  # (Nq,)
        wf = point_ops.aggregate(s_feats, neighbor_indices, w)  # (Nq, K, Cin)
        out = wf.reshape(wf.shape[0], -1) @ self.weights.reshape(-1, self.out_channels)
        out = out / count[:, None]
        if self.bias is not None:
            out = out + self.bias
        return out

    def influence(
        self, q_points: torch.Tensor, s_points: torch.Tensor, neighbor_indices: torch.Tensor
    ) -> torch.Tensor:
        """(Nq, H, K) kernel influences max(0, 1 - ||(s_h - q) - k_k|| / sigma)."""
        return point_ops.influence(
            q_points, s_points, neighbor_indices, self.kernel_points, self.sigma
        )

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"radius={self.radius:g}, sigma={self.sigma:g}"
        )


class PointGroupNorm(nn.Module):
    """GroupNorm on (N, C) point features (all N points form the 'spatial' dimension)."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(num_groups(channels), channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = self.norm  # an nn.GroupNorm: its parameters and state-dict keys
        return point_ops.group_norm(x, n.num_groups, n.weight, n.bias, n.eps)


class UnaryBlock(nn.Module):
    """Linear -> GroupNorm -> optional LeakyReLU(0.2) on (N, C)."""

    def __init__(self, cin: int, cout: int, act: bool = True):
        super().__init__()
        self.mlp = nn.Linear(cin, cout)
        self.norm = PointGroupNorm(cout)
        self.act = nn.LeakyReLU(LEAKY_SLOPE) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.mlp(x)))


class KPConvBlock(nn.Module):
    """KPConv -> GroupNorm -> LeakyReLU(0.2)."""

    def __init__(self, cin: int, cout: int, radius: float, sigma: float, kernel_size: int = 15):
        super().__init__()
        self.conv = KPConv(cin, cout, radius, sigma, kernel_size)
        self.norm = PointGroupNorm(cout)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, s_feats, q_points, s_points, neighbor_indices, influence=None):
        out = self.conv(s_feats, q_points, s_points, neighbor_indices, influence)
        return self.act(self.norm(out))


class KPResidualBlock(nn.Module):
    """Bottleneck residual KPConv block (optionally strided: queries are a subsampled level)."""

    def __init__(
        self,
        cin: int,
        cout: int,
        radius: float,
        sigma: float,
        strided: bool = False,
        kernel_size: int = 15,
    ):
        super().__init__()
        mid = max(cout // 4, 1)
        self.strided = bool(strided)
        self.unary1 = UnaryBlock(cin, mid)  # always, as vision3d (also when cin == mid)
        self.conv = KPConvBlock(mid, mid, radius, sigma, kernel_size)
        self.unary2 = UnaryBlock(mid, cout, act=False)
        self.shortcut = UnaryBlock(cin, cout, act=False) if cin != cout else nn.Identity()
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, s_feats, q_points, s_points, neighbor_indices, influence=None):
        x = self.unary1(s_feats)
        x = self.conv(x, q_points, s_points, neighbor_indices, influence)
        x = self.unary2(x)
        sc = max_pool(s_feats, neighbor_indices) if self.strided else s_feats
        return self.act(x + self.shortcut(sc))
