"""Bridge (B2-3Dnet): gradient reversal, domain loss, sampled tokens, max distance, hinge."""

import math

import pytest
import torch
import torch.nn.functional as F

from oca_bench.models.baselines import build_adapter
from oca_bench.models.baselines.bridge import (
    BridgeAdapter,
    CrossOnlyTransformer,
    DomainClassifier,
    UncertaintySampler,
    grad_reverse,
    max_distance,
)
from oca_bench.models.baselines.common import merge_levels

DIMS = dict(fine_dim=8, coarse_dim=16, coarse_grid=(4, 8), num_levels=3)


@pytest.mark.parametrize("lam", [0.01, 0.003, 1.0])
def test_grad_reverse_sign_and_scale(lam):
    x = torch.randn(5, 3, requires_grad=True)
    g = torch.randn(5, 3)
    y = grad_reverse(x, lam)
    torch.testing.assert_close(y, x)
    (y * g).sum().backward()
    torch.testing.assert_close(x.grad, -lam * g)


def test_domain_classifier_reverses_the_feature_gradient():
    torch.manual_seed(0)
    clf = DomainClassifier(16, grl_lambda=0.01)
    feats = torch.randn(20, 16, requires_grad=True)
    labels = torch.randint(0, 2, (20,))
    F.cross_entropy(clf(feats), labels).backward()
    rev = feats.grad.clone()
    feats.grad = None
    F.cross_entropy(clf.mlp(feats), labels).backward()  # same MLP without the GRL
    torch.testing.assert_close(rev, -0.01 * feats.grad)


def test_max_distance_bounds_every_version():
    torch.manual_seed(1)
    img = F.normalize(torch.randn(12, 16), dim=1)
    versions = [F.normalize(torch.randn(7, 16), dim=1) for _ in range(3)]
    d = max_distance(img, versions)
    each = [torch.sqrt(((img[:, None] - q[None]) ** 2).sum(-1) + 1e-8) for q in versions]
    for e in each:
        assert (d >= e - 1e-6).all()
    torch.testing.assert_close(d, torch.stack(each).amax(0), rtol=1e-5, atol=1e-5)


def test_sampler_entropy_variance_and_mean_mode():
    torch.manual_seed(2)
    dim, hw = 4, (40, 50)
    s = UncertaintySampler(dim, hw, dropout=0.5)
    fmap = torch.randn(1, dim, *hw)
    res = s(fmap, sample=True)
    assert res["tokens"].shape == (hw[0] * hw[1], dim)
    sigma2 = F.softplus(s.var_head(fmap.reshape(1, -1))[0]) + 1e-6
    torch.testing.assert_close(res["sigma2"], sigma2)
    ent = 0.5 * (dim * math.log(2 * math.pi) + sum(math.log(v) for v in sigma2.tolist()))
    assert res["entropy"].item() == pytest.approx(ent, rel=1e-5)
    # mu after dropout 0.5 is 0 or 2 x the spatial mean; tokens scatter with std sqrt(sigma2)
    mean = fmap.mean(dim=(0, 2, 3))
    mu = res["mu"]
    assert torch.all(torch.isclose(mu, 0 * mean) | torch.isclose(mu, 2 * mean))
    emp_std = (res["tokens"] - mu).std(dim=0)
    torch.testing.assert_close(emp_std, sigma2.sqrt(), rtol=0.08, atol=1e-3)
    det = s(fmap, sample=False)
    torch.testing.assert_close(det["tokens"], mean.expand(hw[0] * hw[1], dim))
    with pytest.raises(ValueError, match="coarse_grid"):
        s(torch.randn(1, dim, 4, 4))


def test_cross_only_transformer_shares_each_block_across_directions():
    torch.manual_seed(3)
    t = CrossOnlyTransformer(16, num_heads=4, num_blocks=2).eval()
    tok, pcd = torch.randn(9, 16), torch.randn(5, 16)
    out = t(tok, pcd)
    a, p = tok, pcd
    for blk in t.blocks:
        a = blk(a, p)
        p = blk(p, a)
    torch.testing.assert_close(out, t.out_proj(p))
    assert out.shape == (5, 16)


def _out(seed=4):
    torch.manual_seed(seed)
    levels = [torch.randn(1, 16, 4, 8), torch.randn(1, 16, 2, 4), torch.randn(1, 16, 1, 2)]
    img_c = merge_levels(levels).requires_grad_(True)
    pcd_c = torch.randn(11, 16, requires_grad=True)
    return {"img_feats_c": img_c, "pcd_feats_c": pcd_c, "img_levels": levels}


def test_adapter_losses_distance_and_backprop():
    ad = build_adapter("bridge", **DIMS)
    assert isinstance(ad, BridgeAdapter) and ad.schedule == "one_stage"
    out = ad.coarse_features(_out())
    assert len(out["bridge/pcd_versions"]) == 2 and out["bridge/entropies"].shape == (2,)
    i_n, p_n = F.normalize(out["img_feats_c"], dim=1), F.normalize(out["pcd_feats_c"], dim=1)
    d = ad.coarse_distance(i_n, p_n, out)
    base = torch.sqrt(torch.clamp(2 - 2 * i_n @ p_n.T, min=0) + 1e-8)
    assert d.shape == base.shape and (d >= base - 1e-6).all() and (d > base + 1e-4).any()
    losses = ad.extra_losses(out, {})
    hinge = sum(max(0.0, 15.0 - h) for h in out["bridge/entropies"].tolist())
    assert losses["bridge/entropy_hinge"].item() == pytest.approx(hinge, abs=1e-4)
    logits = ad.domain.mlp(torch.cat([out["pcd_feats_c"], out["img_feats_c"]]))
    labels = torch.tensor([0] * 11 + [1] * out["img_feats_c"].shape[0])
    assert losses["bridge/domain"].item() == pytest.approx(
        F.cross_entropy(logits, labels).item(), rel=1e-5
    )
    (d.mean() + sum(losses.values())).backward()
    assert out["pcd_feats_c"].grad is not None
    assert all(p.grad is not None for p in ad.domain.parameters())
    assert all(p.grad is not None for p in ad.cross.parameters())


def test_domain_loss_really_backprops_unless_quirk():
    live = build_adapter("bridge", **DIMS)
    quirk = build_adapter("bridge", released_domain_quirk=True, **DIMS)
    quirk.load_state_dict(live.state_dict())
    for ad, has_grad in [(live, True), (quirk, False)]:
        out = ad.coarse_features(_out())
        losses = ad.extra_losses(out, {})
        assert losses["bridge/domain"].requires_grad == has_grad
        assert losses["bridge/domain"].item() > 0.0  # still logged under the quirk
        (losses["bridge/domain"] + out["pcd_feats_c"].sum()).backward()
        assert (ad.domain.mlp[0].weight.grad is not None) == has_grad


def test_eval_sampling_modes_are_deterministic():
    ad = build_adapter("bridge", **DIMS).eval()
    a = ad.coarse_features(_out())["bridge/pcd_versions"][-1]
    b = ad.coarse_features(_out())["bridge/pcd_versions"][-1]
    torch.testing.assert_close(a, b)  # seeded sampling at test time
    ad_mean = build_adapter("bridge", eval_sampling="mean", **DIMS).eval()
    ad_mean.load_state_dict(ad.state_dict())
    c = ad_mean.coarse_features(_out())["bridge/pcd_versions"][-1]
    assert not torch.allclose(a, c)
    with pytest.raises(ValueError, match="eval_sampling"):
        build_adapter("bridge", eval_sampling="x", **DIMS)
