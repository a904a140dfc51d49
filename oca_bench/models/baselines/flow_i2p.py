"""Flow-I2P (An et al., IJCV 2025) on the 2D3D-MATR skeleton: 4 C-flow layers on the fine features.

Source: the authors' demo code (`anpei96/Flow-I2P-demo`, `cov_diff_net_full.py`), described in
`docs/reference.md` B1; the paper's B-flow equations were not available.

One C-flow layer (``CFlowLayer``) with C channels, fine image features X_I (C x HW) and fine point
features X_P (C x N):

1. Z_I = ReLU(BN(Conv3x3(X_I))), Z_P = ReLU(Linear(X_P)).
2. Channel covariances Sigma_I = cov(Z_I), Sigma_P = cov(Z_P) (C x C; centred, 1/(n-1)).
3. Cross term: A_I = softmax_row(Sigma_P (Sigma_I + eps I)^-1 / C),
   A_P = softmax_row(Sigma_I (Sigma_P + eps I)^-1 / C); Y^x = A Z.
4. Self term: Y^s = softmax_row(Sigma Sigma^T / C) Z (per modality).
5. Euler update: X <- (1 - tau) X + tau (Y^x + Y^s) / 2, tau = 0.2; computed as one product,
   (Y^x + Y^s) / 2 = ((A^x + A^s) / 2) Z, and ``torch.lerp``.

The adapter stacks 4 layers with their own weights right after the backbones
(``fine_features`` hook); the coarse path is untouched, so C-flow changes fine matching only.
Schedule ``two_stage``: stage 1 is Matr's own pretraining stage (E1 epochs, shared with Matr),
stage 2 loads it and trains ceil(E1 / 2) more epochs with the C-flow layers on (the demo's
"enable them in the fine-tuning stage"; its code trains 20 + ~10 epochs).

Deviations and guesses (all flagged):
- OCA protocol: RGB image + colourless points, no priors. The original's 12-channel image
  (RGB + DSINE normals + Sobel gradients) and 4-channel point input (normals + curvature) are
  dropped, so Flow-I2P here is MATR + fine-level C-flow + two-stage training.
- The inverse is computed with ``torch.linalg.solve`` in float64 (autocast off) with
  ``eps = 1e-4`` (the demo's explicit inverse with eps = 1e-6 is numerically fragile).
- ``self_term=False`` gives the lighter ``CovDiFF`` (cross term only; the demo uses tau = 0.1
  there).
- The few-sample (5 %) training subset of the demo is a data choice, not modelled here.
"""

from __future__ import annotations

import torch
from torch import nn

from oca_bench.models.baselines.base import BaselineAdapter, register_adapter
from oca_bench.models.baselines.common import channel_cov


def _sym_solve_right(num: torch.Tensor, den: torch.Tensor, eps: float) -> torch.Tensor:
    """num @ (den + eps I)^-1 for symmetric (C, C) ``den`` and ``num``, in float64."""
    eye = torch.eye(den.shape[0], dtype=torch.float64, device=den.device)
    # X (den + eps I) = num  <=>  (den + eps I) X^T = num^T = num (both symmetric)
    x_t = torch.linalg.solve(den.double() + eps * eye, num.double())
    return x_t.t()


class CFlowLayer(nn.Module):
    """One C-flow layer: channel-covariance cross + self attention and an Euler step.

    forward(img_f (1, C, H, W), pcd_f (N, C)) -> (img_f (1, C, H, W), pcd_f (N, C)).
    """

    def __init__(
        self, channels: int = 128, tau: float = 0.2, eps: float = 1e-4, self_term: bool = True
    ) -> None:
        super().__init__()
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"CFlowLayer: tau must be in (0, 1], got {tau}")
        self.channels = int(channels)
        self.tau = float(tau)
        self.eps = float(eps)
        self.self_term = bool(self_term)
        self.img_proj = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1), nn.BatchNorm2d(channels), nn.ReLU()
        )
        self.pcd_proj = nn.Sequential(nn.Linear(channels, channels), nn.ReLU())

    def attention(
        self, z_img: torch.Tensor, z_pcd: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(C, HW), (C, N) projected features -> the aggregated (C, HW), (C, N) updates Y.

        Y = M Z with the (C, C) mix M = (A^x + A^s) / 2 of the cross and self attention (with
        ``self_term``; else M = A^x): one product over the pixels (points) instead of two and
        their sum, the same update up to float rounding."""
        c = self.channels
        with torch.autocast(device_type=z_img.device.type, enabled=False):
            zi, zp = z_img.float(), z_pcd.float()
            s_i, s_p = channel_cov(zi), channel_cov(zp)
            m_i = torch.softmax(_sym_solve_right(s_p, s_i, self.eps) / c, dim=1).float()
            m_p = torch.softmax(_sym_solve_right(s_i, s_p, self.eps) / c, dim=1).float()
            if self.self_term:
                m_i = 0.5 * (m_i + torch.softmax(s_i @ s_i.t() / c, dim=1))
                m_p = 0.5 * (m_p + torch.softmax(s_p @ s_p.t() / c, dim=1))
        return m_i @ zi, m_p @ zp

    def forward(
        self, img_f: torch.Tensor, pcd_f: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if img_f.dim() != 4 or img_f.shape[0] != 1 or img_f.shape[1] != self.channels:
            raise ValueError(
                f"CFlowLayer: img_f must be (1, {self.channels}, H, W), got {tuple(img_f.shape)}"
            )
        if pcd_f.dim() != 2 or pcd_f.shape[1] != self.channels:
            raise ValueError(
                f"CFlowLayer: pcd_f must be (N, {self.channels}), got {tuple(pcd_f.shape)}"
            )
        _, c, h, w = img_f.shape
        z_img = self.img_proj(img_f).flatten(2)[0]  # (C, HW)
        z_pcd = self.pcd_proj(pcd_f).t()  # (C, N)
        y_i, y_p = self.attention(z_img, z_pcd)
        # X + tau (Y - X) = (1 - tau) X + tau Y, one kernel (forward and backward)
        img_out = torch.lerp(img_f, y_i.to(img_f.dtype).reshape(1, c, h, w), self.tau)
        pcd_out = torch.lerp(pcd_f, y_p.to(pcd_f.dtype).t(), self.tau)
        return img_out, pcd_out


@register_adapter
class FlowI2PAdapter(BaselineAdapter):
    """Matr + ``num_layers`` stacked C-flow layers on the fine features (two-stage)."""

    name = "flow_i2p"
    label = "Flow-I2P"
    schedule = "two_stage"

    def __init__(
        self,
        num_layers: int = 4,
        tau: float = 0.2,
        eps: float = 1e-4,
        self_term: bool = True,
        **dims,
    ) -> None:
        super().__init__(**dims)
        if num_layers < 1:
            raise ValueError(f"FlowI2PAdapter: num_layers must be >= 1, got {num_layers}")
        self.layers = nn.ModuleList(
            CFlowLayer(self.fine_dim, tau=tau, eps=eps, self_term=self_term)
            for _ in range(int(num_layers))
        )

    def fine_features(self, out: dict) -> dict:
        img_f, pcd_f = out["img_feats_f"], out["pcd_feats_f"]
        for layer in self.layers:
            img_f, pcd_f = layer(img_f, pcd_f)
        out["img_feats_f"], out["pcd_feats_f"] = img_f, pcd_f
        return out
