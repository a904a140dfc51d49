"""CA-I2P: triplet attention, point self-attention, CMCF covariance loss, GOS Sinkhorn matching."""

import math

import pytest
import torch
import torch.nn.functional as F

from oca_bench.models.baselines import build_adapter
from oca_bench.models.baselines.ca_i2p import (
    CAI2PAdapter,
    ChannelFilter,
    ImageChannelEnhance,
    PointSelfAttention,
    gos_match,
    log_sinkhorn,
)
from oca_bench.models.baselines.common import merge_levels

DIMS = dict(fine_dim=8, coarse_dim=16, coarse_grid=(4, 8), num_levels=3)


def _gate(pooled, gate):
    """Literal conv (no bias) -> eval BatchNorm -> sigmoid on a (1, 2, A, B) pooled map."""
    k = gate.conv.weight.shape[-1]
    y = F.conv2d(pooled, gate.conv.weight, padding=k // 2)
    bn = gate.bn
    y = (y - bn.running_mean.view(1, -1, 1, 1)) / torch.sqrt(
        bn.running_var.view(1, -1, 1, 1) + bn.eps
    )
    return torch.sigmoid(y * bn.weight.view(1, -1, 1, 1) + bn.bias.view(1, -1, 1, 1))


def test_triplet_attention_matches_literal_branches():
    torch.manual_seed(0)
    ice = ImageChannelEnhance(kernel=3).eval()
    with torch.no_grad():
        ice.alpha.fill_(0.7)
        ice.beta.fill_(1.3)
        for g in (ice.gate_c, ice.gate_h, ice.gate_w):
            g.bn.running_mean.uniform_(-0.1, 0.1)
            g.bn.running_var.uniform_(0.5, 1.5)
    x = torch.randn(1, 5, 4, 6)
    with torch.no_grad():
        y = ice(x)
        g_c = _gate(torch.stack([x.amax(1), x.mean(1)], 1), ice.gate_c)  # (1,1,H,W)
        g_h = _gate(torch.stack([x.amax(2), x.mean(2)], 1), ice.gate_h)  # (1,1,C,W)
        pw = torch.stack([x.amax(3), x.mean(3)], 1).transpose(-1, -2)  # (1,2,H,C)
        g_w = _gate(pw, ice.gate_w)  # (1,1,H,C)
        ref = torch.zeros_like(x)
        for c in range(5):
            for h in range(4):
                for w in range(6):
                    gsum = g_c[0, 0, h, w] + g_h[0, 0, c, w] + g_w[0, 0, h, c]
                    ref[0, c, h, w] = 0.7 * x[0, c, h, w] + 1.3 * x[0, c, h, w] * gsum / 3
    torch.testing.assert_close(y, ref, rtol=1e-5, atol=1e-6)


def test_point_self_attention_literal():
    torch.manual_seed(1)
    pce = PointSelfAttention(8)
    x = torch.randn(10, 8)
    q, k, v = (x @ m.weight.T + m.bias for m in (pce.q, pce.k, pce.v))
    ref = x + torch.softmax(q @ k.T / math.sqrt(8), 1) @ v
    torch.testing.assert_close(pce(x), ref)


def test_cmcf_mask_and_covariance_loss():
    torch.manual_seed(2)
    c = 9
    img, pcd = torch.randn(40, c) * 3 + 1, torch.randn(25, c)
    img.requires_grad_(True)
    res = ChannelFilter(c)(img, pcd)

    def inorm(f):  # (n, C) -> per channel over the nodes, biased variance
        return (f - f.mean(0)) / torch.sqrt(f.var(0, unbiased=False) + 1e-5)

    vi = inorm(img).T @ inorm(img) / 40
    vp = inorm(pcd).T @ inorm(pcd) / 25
    var = ((vi - vp) / 2) ** 2
    iu = torch.triu_indices(c, c, offset=1)
    vals = var[iu[0], iu[1]]
    k = (vals >= torch.quantile(vals, 2 / 3)).sum()
    mask = res["mask"]
    assert mask.sum() == k and not mask.tril().any()  # strict upper triangle only
    assert k == math.ceil(len(vals) / 3) or abs(int(k) - len(vals) / 3) <= 1
    # the selected entries are exactly the most modality-sensitive ones
    assert var[mask].min() >= var[iu[0], iu[1]][~mask[iu[0], iu[1]]].max()
    ref = vi[mask].abs().mean() + vp[mask].abs().mean()
    torch.testing.assert_close(res["loss"], ref)
    torch.testing.assert_close(res["img"], img)  # fusion weight starts at 0
    res["loss"].backward()
    assert img.grad is not None and img.grad.abs().sum() > 0


def plain_sinkhorn(cost, eps, iters):
    """Textbook Sinkhorn in the plain domain (float64): u = a / K v, v = b / K^T u."""
    kmat = torch.exp(-cost / eps)
    n, m = cost.shape
    a, b = torch.full((n,), 1 / n, dtype=cost.dtype), torch.full((m,), 1 / m, dtype=cost.dtype)
    u, v = torch.ones(n, dtype=cost.dtype), torch.ones(m, dtype=cost.dtype)
    for _ in range(iters):
        u = a / (kmat @ v)
        v = b / (kmat.T @ u)
    return u[:, None] * kmat * v[None, :]


@pytest.mark.parametrize("n,m", [(7, 5), (4, 9)])
def test_sinkhorn_marginals(n, m):
    torch.manual_seed(3)
    cost = torch.rand(n, m, dtype=torch.float64)
    plan10 = log_sinkhorn(-cost / 0.1, 10).exp()
    torch.testing.assert_close(plan10, plain_sinkhorn(cost, 0.1, 10))
    torch.testing.assert_close(plan10.sum(0), torch.full((m,), 1 / m, dtype=torch.float64))
    plan = log_sinkhorn(-cost / 0.1, 500).exp()
    torch.testing.assert_close(
        plan.sum(1), torch.full((n,), 1 / n, dtype=torch.float64), atol=1e-7, rtol=0
    )
    torch.testing.assert_close(
        plan.sum(0), torch.full((m,), 1 / m, dtype=torch.float64), atol=1e-7, rtol=0
    )


def _dist(a, b):
    return torch.sqrt(torch.clamp(2 - 2 * a @ b.T, min=0) + 1e-8)


def test_gos_recovers_a_permutation_and_respects_masks():
    torch.manual_seed(4)
    n = 12
    pcd = F.normalize(torch.randn(n, 32), dim=1)
    perm = torch.randperm(n)
    img = F.normalize(pcd[perm] + 0.05 * torch.randn(n, 32), dim=1)  # img i <-> pcd perm[i]
    img_mask = torch.ones(n, dtype=torch.bool)
    img_mask[[0, 5]] = False
    pcd_mask = torch.ones(n, dtype=torch.bool)
    ii, pp, sc = gos_match(_dist(img, pcd), img_mask, pcd_mask, eps=0.05, iters=50)
    assert len(ii) == 10  # every valid image node has a mutual partner; no top-up needed
    assert torch.equal(pp, perm[ii]) and img_mask[ii].all() and pcd_mask[pp].all()
    assert len(set(pp.tolist())) == len(pp)  # one-to-one
    assert (sc[:-1] >= sc[1:]).all() and (sc > 0).all() and (sc <= 1 + 1e-6).all()


def test_gos_tops_up_to_min_correspondences():
    torch.manual_seed(5)
    img, pcd = F.normalize(torch.randn(6, 8), dim=1), F.normalize(torch.randn(5, 8), dim=1)
    ones = torch.ones
    mi, mp, _ = gos_match(_dist(img, pcd), ones(6, dtype=bool), ones(5, dtype=bool))
    assert 1 <= len(mi) <= 5 and len(set(mi.tolist())) == len(set(mp.tolist())) == len(mi)
    ii, pp, sc = gos_match(
        _dist(img, pcd), ones(6, dtype=bool), ones(5, dtype=bool), min_correspondences=20
    )
    assert len(ii) == 20 and len({(a, b) for a, b in zip(ii.tolist(), pp.tolist())}) == 20
    assert torch.equal(ii[: len(mi)], mi) and torch.equal(pp[: len(mp)], mp)  # mutual pairs first
    ii, pp, sc = gos_match(
        _dist(img, pcd), ones(6, dtype=bool), ones(5, dtype=bool), min_correspondences=96
    )
    assert len(ii) == 30  # capped at n * m
    none = torch.zeros(5, dtype=torch.bool)
    assert gos_match(_dist(img, pcd), ones(6, dtype=bool), none)[0].numel() == 0


def test_adapter_forward_backward():
    torch.manual_seed(6)
    ad = build_adapter("ca_i2p", **DIMS)
    assert isinstance(ad, CAI2PAdapter) and ad.label == "CA-I2P"
    levels = [torch.randn(1, 16, 4, 8), torch.randn(1, 16, 2, 4), torch.randn(1, 16, 1, 2)]
    img = merge_levels(levels).requires_grad_(True)
    pcd = torch.randn(11, 16, requires_grad=True)
    out = ad.coarse_features({"img_feats_c": img, "pcd_feats_c": pcd, "img_levels": levels})
    assert out["img_feats_c"].shape == img.shape and out["pcd_feats_c"].shape == pcd.shape
    loss = ad.extra_losses(out, {})["ca_i2p/cmcf"]
    (loss + out["img_feats_c"].square().mean() + out["pcd_feats_c"].square().mean()).backward()
    assert img.grad is not None and pcd.grad is not None
    assert ad.ice[0].gate_c.conv.weight.grad is not None and ad.pce[0].q.weight.grad is not None
    i_n, p_n = F.normalize(out["img_feats_c"], dim=1), F.normalize(out["pcd_feats_c"], dim=1)
    d = ad.coarse_distance(i_n.detach(), p_n.detach(), out)
    mask_i, mask_p = torch.ones(len(img), dtype=torch.bool), torch.ones(11, dtype=torch.bool)
    ii, pp, sc = ad.coarse_matcher(d, mask_i, mask_p, out)
    assert 1 <= len(ii) <= 11 and ii.dtype == torch.long  # one-to-one: at most min(Ni, Nc)
    assert len(set(pp.tolist())) == len(pp) and len(set(ii.tolist())) == len(ii)


def test_triplet_attention_trains_on_a_one_by_one_level():
    ice = ImageChannelEnhance().train()
    x = torch.randn(1, 4, 1, 1, requires_grad=True)
    y = ice(x)  # the channel-pooled gate is 1 x 1: running statistics instead of batch ones
    assert y.shape == x.shape and torch.isfinite(y).all()
    y.sum().backward()
    assert x.grad is not None
