"""Image backbone of 2D3D-MATR: ResNet-style encoder + FPN decoder (docs/reference.md M2.2).

GroupNorm + LeakyReLU(0.2) everywhere; convolutions keep their bias. With channels (c0, c1, c2)
= (128, 256, 512) (paper scale):

- encoder: enc1 conv7x7/2 in->c0 (H/2); enc2 2x BasicBlock c0 (H/2); enc3 BasicBlock c0->c1 /2,
  c1->c1 (H/4); enc4 BasicBlock c1->c2 /2, c2->c2 (H/8)
- decoder (bilinear, align_corners=True): L4 = 1x1(enc4) -> **coarse** (1, c2, H/8, W/8);
  L3 = conv3x3-GN-act, conv3x3 on 1x1(enc3) + up(L4); L2 likewise on 1x1(enc2) + up(L3);
  L1 = 1x1(enc1) + L2, upsampled to H x W, conv3x3-GN-act, conv3x3, 1x1 out_proj
  -> **fine** (1, fine_dim, H, W).

forward(image (1, C_in, H, W)) -> {"fine": (1, fine_dim, H, W), "coarse": (1, c2, H/8, W/8)}.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

LEAKY_SLOPE = 0.2


def num_groups(channels: int) -> int:
    """MATR's GroupNorm rule: the largest power of two <= 32 leaving >= 8 channels per group."""
    groups = 32
    while groups > 1 and channels // groups < 8:
        groups //= 2
    while channels % groups:
        groups //= 2
    return max(groups, 1)


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(num_groups(channels), channels)


class ConvBlock(nn.Module):
    """conv (bias kept) -> GroupNorm -> optional LeakyReLU(0.2)."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, act: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2)
        self.norm = group_norm(cout)
        self.act = nn.LeakyReLU(LEAKY_SLOPE) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))


class BasicBlock(nn.Module):
    """conv3x3(stride)-GN-act, conv3x3-GN; shortcut identity (stride 1, cin == cout) or a 3x3
    conv(stride)+GN; add; act."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = ConvBlock(cin, cout, 3, stride)
        self.conv2 = ConvBlock(cout, cout, 3, 1, act=False)
        if stride == 1 and cin == cout:
            self.shortcut = nn.Identity()
        else:
            self.shortcut = ConvBlock(cin, cout, 3, stride, act=False)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.conv2(self.conv1(x)) + self.shortcut(x))


def channels_last(x: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) ``x`` copied into channels-last strides (N: H W C, C: 1, H: W C, W: C), also
    for C = 1, where ``x.contiguous(memory_format=torch.channels_last)`` keeps the plain strides
    and every convolution after it then runs on plain maps, reordered to oneDNN's blocked form
    and back at each call (about 5 ms of a scale=cpu image backbone forward + backward)."""
    n, c, h, w = x.shape
    if x.stride()[1] == 1 and x.is_contiguous(memory_format=torch.channels_last):
        return x
    return torch.empty_strided(
        x.shape, (h * w * c, 1, w * c, c), dtype=x.dtype, device=x.device
    ).copy_(x)


def _up(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


def pixel_rows(feats: torch.Tensor) -> torch.Tensor:
    """(1, C, H, W) map -> (H W, C) pixel-major rows (row v * W + u): a view, contiguous when
    the map is channels-last (the image backbone's), so gathering rows copies no map."""
    return feats[0].permute(1, 2, 0).reshape(-1, feats.shape[1])


def conv1x1(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """``conv(x)`` for a 1x1 ``conv`` as a matrix product over the channels of a channels-last
    ``x`` (a view, no copy), without the convolution backward's slow path when the incoming
    gradient is not channels-last (the fine map's, read back as (C, H * W) by the losses): ~1.3x
    faster image backbone forward + backward at scale=cpu. The same sums in another order
    (GEMM vs oneDNN): the golden's correspondence scores move by <= 3.2e-7 relative. Used for
    the full-resolution out_proj only: on the lateral 1x1s it moved a gradient norm by 1.6e-5."""
    w = conv.weight.view(conv.out_channels, conv.in_channels)
    return F.linear(x.permute(0, 2, 3, 1), w, conv.bias).permute(0, 3, 1, 2)


class ImageBackbone(nn.Module):
    """ResNet-FPN with a fine full-resolution output and a coarse 1/8 output."""

    def __init__(
        self,
        in_channels: int = 1,
        channels: tuple[int, int, int] | list[int] = (128, 256, 512),
        fine_dim: int = 128,
    ):
        super().__init__()
        if len(channels) != 3:
            raise ValueError(f"ImageBackbone: channels must have 3 entries, got {channels}")
        c0, c1, c2 = (int(c) for c in channels)
        self.in_channels = int(in_channels)
        self.coarse_dim = c2
        self.fine_dim = int(fine_dim)
        self.enc1 = ConvBlock(in_channels, c0, 7, stride=2)
        self.enc2 = nn.Sequential(BasicBlock(c0, c0), BasicBlock(c0, c0))
        self.enc3 = nn.Sequential(BasicBlock(c0, c1, 2), BasicBlock(c1, c1))
        self.enc4 = nn.Sequential(BasicBlock(c1, c2, 2), BasicBlock(c2, c2))
        self.lat4 = nn.Conv2d(c2, c2, 1)
        self.lat3 = nn.Conv2d(c1, c2, 1)
        self.dec3 = nn.Sequential(ConvBlock(c2, c2, 3), nn.Conv2d(c2, c1, 3, padding=1))
        self.lat2 = nn.Conv2d(c0, c1, 1)
        self.dec2 = nn.Sequential(ConvBlock(c1, c1, 3), nn.Conv2d(c1, c0, 3, padding=1))
        self.lat1 = nn.Conv2d(c0, c0, 1)
        self.dec1 = nn.Sequential(ConvBlock(c0, c0, 3), nn.Conv2d(c0, c0, 3, padding=1))
        self.out_proj = nn.Conv2d(c0, fine_dim, 1)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        if image.dim() != 4 or image.shape[1] != self.in_channels:
            raise ValueError(
                f"ImageBackbone expects (1, {self.in_channels}, H, W), got {tuple(image.shape)}"
            )
        H, W = image.shape[-2:]
        if H % 8 or W % 8:
            raise ValueError(f"ImageBackbone: image size {H}x{W} must be divisible by 8")
        # channels-last activations: faster convolutions on CPU (oneDNN, no reorders)
        image = channels_last(image)
        e1 = self.enc1(image)  # (1, c0, H/2, W/2)
        e2 = self.enc2(e1)  # (1, c0, H/2, W/2)
        e3 = self.enc3(e2)  # (1, c1, H/4, W/4)
        e4 = self.enc4(e3)  # (1, c2, H/8, W/8)
        l4 = self.lat4(e4)
        l3 = self.dec3(self.lat3(e3) + _up(l4, e3.shape[-2:]))
        l2 = self.dec2(self.lat2(e2) + _up(l3, e2.shape[-2:]))
        l1 = self.lat1(e1) + l2
        fine = conv1x1(self.out_proj, self.dec1(_up(l1, (H, W))))
        return {"fine": fine, "coarse": l4}
