"""Bridge / B2-3Dnet (Cheng et al., AAAI 2025) on the 2D3D-MATR skeleton.

Source: the official code `Czx-ustc/B23Dnet` (7-Scenes variant), the AAAI'25 poster and
`docs/reference.md` B2. Both modules act on the coarse features after the MATR transformer
and image pyramid (``coarse_features`` hook), before OCA and L2 normalisation.

- AMAM: coarse point nodes (Nc, c) and all image nodes (Ni, c) -> gradient reversal (forward
  identity, backward -lambda * grad) -> domain MLP c->128->64->2 (ReLU); labels point = 0,
  image = 1; cross-entropy L_d. Here L_d really back-propagates (added to the total loss).
  ``released_domain_quirk=True`` reproduces the released code, where L_d is computed but never
  back-propagated: the term is then returned detached (logged, no gradient; the logged total
  then includes it as a constant).
- UHMM: for each sampled pyramid level l (default 0 and 1) with map F_l (1, c, h_l, w_l):
  mu_l = dropout_{0.5}(spatial mean of F_l) (dropout always on, as released),
  sigma2_l = softplus(Dense(F_l flattened, c*h_l*w_l -> c)) + 1e-6 (the released conv whose kernel
  is the whole map), z ~ N(mu_l, diag sigma2_l): h_l*w_l unstructured tokens by
  reparameterisation. Entropy H_l = 0.5 (d log 2 pi + sum_c log sigma2_l,c) (the code's form,
  without the +d of the exact Gaussian entropy). A cross-only transformer T' (6 blocks, each one
  post-LN attention layer shared by both directions: tok <- L(tok, pcd); pcd <- L(pcd, tok); no
  input projection, no positional embedding, final Linear c->c; shared across stages) gives extra
  point-feature versions q1 = MATR point features, q_{k+1} = T'(z_k, q_k)_pcd.
- Score: D = max_k sqrt(2 - 2 x_hat . q_hat_k + 1e-8) element-wise over the versions (the most
  pessimistic distance), used by BOTH the coarse circle loss and the coarse matcher.
- Losses: sum_l relu(gamma - H_l) (gamma = 15, the code's per-level hinge) + L_d.

Deviations and guesses: L_d weight 1 (unstated; the GRL lambda already scales it). At test time
``eval_sampling="seeded"`` (default, faithful) samples with a fixed seed and keeps the mu dropout;
``"mean"`` uses z = mu without dropout (deterministic). ``real_levels`` appends stages fed with a
real pyramid level instead of samples (the RGB-D V2 code's q4 from level 2), off by default. The
version q1 seen by the distance is the skeleton's final point feature (after OCA when it is on),
while q2, q3 are computed from the pre-OCA features. T' uses the skeleton's
``TransformerLayer`` (the vision3d layer of MATR's fusion transformer, 4 heads).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from oca_bench.models.baselines.base import BaselineAdapter, register_adapter
from oca_bench.models.baselines.common import split_levels
from oca_bench.models.image_pyramid import level_grids
from oca_bench.models.transformer import TransformerLayer
from oca_bench.util import determinism


class _GradReverse(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, lam: float) -> torch.Tensor:
        ctx.lam = lam
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return -ctx.lam * grad, None


def grad_reverse(x: torch.Tensor, lam: float) -> torch.Tensor:
    """Identity forward; the gradient is multiplied by -lam on the way back."""
    return _GradReverse.apply(x, float(lam))


class DomainClassifier(nn.Module):
    """GRL + MLP dim->128->64->2: (n, dim) features -> (n, 2) logits (0 = point, 1 = image)."""

    def __init__(self, dim: int = 256, grl_lambda: float = 0.01) -> None:
        super().__init__()
        self.grl_lambda = float(grl_lambda)
        self.mlp = nn.Sequential(
            nn.Linear(dim, 128), nn.ReLU(), nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 2)
        )

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.mlp(grad_reverse(feats, self.grl_lambda))


class CrossOnlyTransformer(nn.Module):
    """T': ``num_blocks`` cross blocks; forward(tokens (m, c), pcd (n, c)) -> pcd (n, c)."""

    def __init__(self, dim: int = 256, num_heads: int = 4, num_blocks: int = 6) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(TransformerLayer(dim, num_heads) for _ in range(num_blocks))
        self.out_proj = nn.Linear(dim, dim)

    def forward(self, tokens: torch.Tensor, pcd: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            tokens = block(tokens, pcd)
            pcd = block(pcd, tokens)
        return self.out_proj(pcd)  # the image output is discarded, as released


class UncertaintySampler(nn.Module):
    """One pyramid level: (1, c, h, w) -> dict tokens (h*w, c), mu (c,), sigma2 (c,), entropy ()."""

    def __init__(
        self, dim: int, hw: tuple[int, int], dropout: float = 0.5, activation: str = "softplus"
    ) -> None:
        super().__init__()
        if activation not in ("softplus", "relu"):
            raise ValueError(f"UncertaintySampler: activation {activation!r} not softplus|relu")
        self.dim, self.hw, self.dropout, self.activation = (
            dim,
            tuple(hw),
            float(dropout),
            activation,
        )
        self.var_head = nn.Linear(dim * hw[0] * hw[1], dim)  # == conv with a whole-map kernel

    def forward(
        self, fmap: torch.Tensor, sample: bool = True, generator: torch.Generator | None = None
    ) -> dict:
        if tuple(fmap.shape[-2:]) != self.hw or fmap.shape[1] != self.dim:
            raise ValueError(
                f"UncertaintySampler: expected (1, {self.dim}, {self.hw[0]}, {self.hw[1]}), "
                f"got {tuple(fmap.shape)}; coarse_grid must match the skeleton's"
            )
        raw = self.var_head(fmap.reshape(1, -1))[0]
        act = F.softplus(raw) if self.activation == "softplus" else F.relu(raw)
        sigma2 = act + 1e-6
        mu = fmap.mean(dim=(0, 2, 3))
        n = self.hw[0] * self.hw[1]
        if sample:
            # dropout always on, as released; mask and noise from ``generator`` when given
            mu = determinism.dropout(mu, self.dropout, generator)
            noise = determinism.randn((n, self.dim), fmap, generator)
            tokens = mu + noise * sigma2.sqrt()
        else:
            tokens = mu.expand(n, self.dim)
        entropy = 0.5 * (self.dim * math.log(2 * math.pi) + torch.log(sigma2).sum())
        return {"tokens": tokens, "mu": mu, "sigma2": sigma2, "entropy": entropy}


def max_distance(img_norm: torch.Tensor, versions_norm: list[torch.Tensor]) -> torch.Tensor:
    """(Ni, c) and K x (Nc, c) normalised -> (Ni, Nc) element-wise max of sqrt(2 - 2 cos + 1e-8)."""
    dists = [
        torch.sqrt(torch.clamp(2.0 - 2.0 * img_norm @ q.t(), min=0.0) + 1e-8) for q in versions_norm
    ]
    return torch.stack(dists, dim=0).amax(dim=0)


@register_adapter
class BridgeAdapter(BaselineAdapter):
    """Matr + AMAM (GRL domain classifier) + UHMM (sampled tokens, T', max distance, hinge)."""

    name = "bridge"
    label = "Bridge"
    schedule = "one_stage"

    def __init__(
        self,
        levels: tuple[int, ...] | list[int] = (0, 1),
        real_levels: tuple[int, ...] | list[int] = (),
        grl_lambda: float = 0.01,
        gamma: float = 15.0,
        domain_weight: float = 1.0,
        mu_dropout: float = 0.5,
        variance_activation: str = "softplus",
        num_blocks: int = 6,
        num_heads: int = 4,
        eval_sampling: str = "seeded",
        eval_seed: int = 0,
        released_domain_quirk: bool = False,
        **dims,
    ) -> None:
        super().__init__(**dims)
        if eval_sampling not in ("seeded", "mean"):
            raise ValueError(f"BridgeAdapter: eval_sampling {eval_sampling!r} not seeded|mean")
        for lv in (*levels, *real_levels):
            if not 0 <= lv < self.num_levels:
                raise ValueError(f"BridgeAdapter: level {lv} outside 0..{self.num_levels - 1}")
        c, hw = self.coarse_dim, level_grids(self.coarse_grid, self.num_levels)
        self.levels, self.real_levels = tuple(levels), tuple(real_levels)
        self.gamma, self.domain_weight = float(gamma), float(domain_weight)
        self.eval_sampling, self.eval_seed = eval_sampling, int(eval_seed)
        self.released_domain_quirk = bool(released_domain_quirk)
        self.samplers = nn.ModuleDict(
            {
                str(lv): UncertaintySampler(c, hw[lv], mu_dropout, variance_activation)
                for lv in self.levels
            }
        )
        self.cross = CrossOnlyTransformer(c, num_heads, num_blocks)
        self.domain = DomainClassifier(c, grl_lambda)

    def coarse_features(self, out: dict) -> dict:
        img_c, pcd_c = out["img_feats_c"], out["pcd_feats_c"]
        maps = split_levels(img_c, out["img_levels"])
        sample = self.training or self.eval_sampling == "seeded"
        gen = out.get("generator")  # the training step's (oca_bench.util.determinism)
        if not self.training:
            gen = torch.Generator(device=img_c.device).manual_seed(self.eval_seed)
        q, versions, entropies = pcd_c, [], []
        for lv in self.levels:
            res = self.samplers[str(lv)](maps[lv], sample=sample, generator=gen)
            entropies.append(res["entropy"])
            q = self.cross(res["tokens"], q)
            versions.append(q)
        for lv in self.real_levels:
            q = self.cross(maps[lv].flatten(2)[0].t(), q)
            versions.append(q)
        out["bridge/pcd_versions"] = versions  # K-1 x (Nc, c), unnormalised
        out["bridge/entropies"] = torch.stack(entropies) if entropies else img_c.new_zeros(0)
        out["bridge/domain_logits"] = self.domain(torch.cat([pcd_c, img_c], dim=0))
        out["bridge/domain_labels"] = torch.cat(
            [
                torch.zeros(pcd_c.shape[0], dtype=torch.long, device=pcd_c.device),
                torch.ones(img_c.shape[0], dtype=torch.long, device=img_c.device),
            ]
        )
        return out

    def coarse_distance(
        self, img_c_norm: torch.Tensor, pcd_c_norm: torch.Tensor, out: dict
    ) -> torch.Tensor:
        versions = [pcd_c_norm] + [F.normalize(q, dim=1) for q in out["bridge/pcd_versions"]]
        return max_distance(img_c_norm, versions)

    def extra_losses(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        hinge = torch.relu(self.gamma - out["bridge/entropies"]).sum()
        domain = F.cross_entropy(out["bridge/domain_logits"], out["bridge/domain_labels"])
        domain = self.domain_weight * domain
        if self.released_domain_quirk:
            domain = domain.detach()
        return {"bridge/entropy_hinge": hinge, "bridge/domain": domain}
