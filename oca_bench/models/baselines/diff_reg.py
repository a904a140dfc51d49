"""Diff-Reg (Wu et al., 2024) as the OCA paper compares it (Table 6, Appendix E): the coarse
attention matrix denoised by a small U-Net over T reverse-diffusion steps, without metric depth.

The original Diff-Reg denoises the 2D-3D matching matrix during backward diffusion and uses
accurate metric depth to lift 2D-3D correspondences to 3D-3D ones (outliers removed by ICP).
The OCA authors "modified Diff-Reg to use only a U-Net-based neural network to denoise A[k] from
A[k+1] during backward diffusion" (Appendix E); their code is not public. This is OUR
RECONSTRUCTION of that modification on the 2D3D-MATR skeleton, at the ``coarse_distance`` hook
(after the transformer, the pyramid and the L2 normalisation; nothing else changes):

    S      = x̂ ŷᵀ                          (N_img, N_pcd) cosine of the coarse node features
    a_k    = oca_forms.ddpm_levels(T)      ᾱ at T uniformly spaced steps of the linear β
                                           schedule 1e-4 .. 0.02 over 1000 (a_T = 1)
    ε      = oca_forms.start_noise         a fixed N(0, 1) draw (seeded: deterministic)
    A[0]   = √a_0 S + √(1 - a_0) ε         the condition diffused to the first level
    for k = 0 .. T-1 (DDIM, η = 0):
        Â  = S + U([A[k], S, √(1 - a_k)])  the U-Net's x0-prediction, a residual on S
        ε̂  = (A[k] - √a_k Â) / √(1 - a_k)
        A[k+1] = √a_{k+1} Â + √(1 - a_{k+1}) ε̂        (A[T] = the last Â)
    coarse distance = sqrt(max(2 - 2 A[T], 0) + 1e-8)  (MATR's form, on the denoised A)

U is a small 2D U-Net over the (N_img, N_pcd) matrix seen as a 3-channel image (the noisy
matrix, the condition S, a constant channel with the step's noise level): two 3x3 conv blocks
(GELU) at full resolution with ``channels`` maps, a stride-2 conv down to 2 x ``channels``, a
block there, a bilinear upsampling back to the skip's size, concatenation with the skip, a block
and a 1x1 conv to one map. Its last conv starts at zero, so an untrained Diff-Reg is Matr
exactly (A[T] = S). It is trained by the skeleton's losses only (MATR's coarse and fine circle
losses: the coarse loss reads the denoised distance; no diffusion loss), and its distance feeds
the coarse matcher as every baseline's does.

Guesses (none stated by the authors): T = 3 steps, 8 channels, the fixed noise draw, the
x0-parameterisation as a residual on S, the noise-level channel, no extra loss.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from oca_bench.models.baselines.base import BaselineAdapter, register_adapter
from oca_bench.oca.forms import ddpm_levels, start_noise


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.GELU(),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.GELU(),
    )


class SmallUNet(nn.Module):
    """(B, c_in, H, W) -> (B, 1, H, W), any H, W >= 1; the output conv starts at zero."""

    def __init__(self, c_in: int = 3, channels: int = 8) -> None:
        super().__init__()
        c = int(channels)
        self.enc = _block(c_in, c)
        self.down = nn.Conv2d(c, 2 * c, 3, stride=2, padding=1)
        self.mid = _block(2 * c, 2 * c)
        self.dec = _block(3 * c, c)
        self.out = nn.Conv2d(c, 1, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skip = self.enc(x)
        mid = self.mid(F.gelu(self.down(skip)))
        up = F.interpolate(mid, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(self.dec(torch.cat([up, skip], dim=1)))


@register_adapter
class DiffRegAdapter(BaselineAdapter):
    """Matr + a U-Net denoising the coarse attention over T DDIM steps (no metric depth)."""

    name = "diff_reg"
    label = "Diff-Reg"
    schedule = "one_stage"
    note = (
        "the OCA authors' U-Net-only modification (Appendix E, no metric depth), reconstructed: "
        "a small 2D U-Net denoises the coarse attention over T DDIM steps; not Diff-Reg's code"
    )

    def __init__(self, steps: int = 3, channels: int = 8, **dims) -> None:
        super().__init__(**dims)
        if int(steps) < 1 or int(channels) < 1:
            raise ValueError(f"DiffRegAdapter: steps >= 1 and channels >= 1 ({steps}, {channels})")
        self.steps = int(steps)
        self.levels = ddpm_levels(self.steps)
        self.unet = SmallUNet(3, int(channels))

    def denoise(self, S: torch.Tensor) -> list[torch.Tensor]:
        """(N, M) condition -> [A[0], ..., A[T]] (the reverse process of the docstring)."""
        a = self.levels
        eps = start_noise(S.shape[0], S.shape[1], S)
        A = math.sqrt(a[0]) * S + math.sqrt(1.0 - a[0]) * eps
        out = [A]
        for k in range(self.steps):
            level = torch.full_like(S, math.sqrt(1.0 - a[k]))
            x0 = S + self.unet(torch.stack([A, S, level])[None])[0, 0]
            eps_hat = (A - math.sqrt(a[k]) * x0) / math.sqrt(1.0 - a[k])
            A = math.sqrt(a[k + 1]) * x0 + math.sqrt(1.0 - a[k + 1]) * eps_hat
            out.append(A)
        return out

    def coarse_distance(
        self, img_c_norm: torch.Tensor, pcd_c_norm: torch.Tensor, out: dict
    ) -> torch.Tensor:
        A = self.denoise(img_c_norm @ pcd_c_norm.t())[-1]
        out["diff_reg/attention"] = A
        return torch.sqrt(torch.clamp(2.0 - 2.0 * A, min=0.0) + 1e-8)
