"""All four added baselines through the real I2PSkeleton at smoke scale: forward, loss, backward,
matching, with and without OCA, and the two-stage switch."""

import pytest
import torch
from toy_batch import skeleton_kwargs, toy_batch_for_scale

from oca_bench.models.baselines.common import count_parameters
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca.layer import OCA

SMALL = skeleton_kwargs("smoke")
ADAPTER_KW = {"ldf_i2p": {"min_detected": 10}, "bridge": {}, "ca_i2p": {}, "flow_i2p": {}}


@pytest.fixture(scope="module")
def batch():
    return toy_batch_for_scale("smoke", 0)


def _model(name, oca=None):
    torch.manual_seed(0)
    return I2PSkeleton(adapter=name, adapter_kwargs=ADAPTER_KW[name], oca=oca, **SMALL)


EXTRA = {
    "flow_i2p": set(),
    "bridge": {"bridge/entropy_hinge", "bridge/domain"},
    "ca_i2p": {"ca_i2p/cmcf"},
    "ldf_i2p": {"ldf/key", "ldf/kp_circle"},
}


@pytest.mark.parametrize("name", sorted(EXTRA))
@pytest.mark.parametrize("with_oca", [False, True])
def test_train_step_and_matching(batch, name, with_oca):
    model = _model(name, OCA() if with_oca else None)
    assert model.adapter.name == name and count_parameters(model.adapter) >= 0
    model.train()
    out = model(batch)
    terms = model.loss(out, batch)
    assert EXTRA[name] <= set(terms)
    assert torch.isfinite(terms["loss"]) and terms["coarse_loss"] > 0
    if name == "bridge":  # the max distance feeds the coarse loss and the matcher
        base = torch.cdist(out["img_feats_c_norm"], out["pcd_feats_c_norm"])
        assert (out["coarse_dist"] >= base - 1e-4).all() and (
            out["coarse_dist"] > base + 1e-3
        ).any()
    terms["loss"].backward()
    grads = [p.grad for p in model.adapter.parameters()]
    assert all(g is None or torch.isfinite(g).all() for g in grads)
    if name != "ldf_i2p":  # the proxy head has no weights of its own
        assert any(g is not None and g.abs().sum() > 0 for g in grads)
    assert any(p.grad is not None for p in model.image_backbone.parameters())
    model.eval()
    with torch.no_grad():
        res = model(batch)
    assert "corr_uv" in res and res["coarse_img_idx"].numel() > 0
    if name == "ca_i2p":  # GOS: one-to-one mutual pairs first
        pairs = list(zip(res["coarse_img_idx"].tolist(), res["coarse_pcd_idx"].tolist()))
        assert len(set(pairs)) == len(pairs)


@pytest.mark.parametrize("name", ["flow_i2p", "ldf_i2p"])
def test_two_stage_inactive_is_matr(batch, name):
    model = _model(name)
    assert model.adapter.schedule == "two_stage"
    matr = I2PSkeleton(adapter="matr", **SMALL)
    missing, unexpected = matr.load_state_dict(model.state_dict(), strict=False)
    assert not missing and all(k.startswith("adapter.") for k in unexpected)
    model.adapter.set_active(False)
    model.eval(), matr.eval()
    with torch.no_grad():
        a, b = model(batch), matr(batch)
        la, lb = model.loss(a, batch), matr.loss(b, batch)
    torch.testing.assert_close(a["img_feats_f"], b["img_feats_f"])
    torch.testing.assert_close(a["coarse_dist"], b["coarse_dist"])
    assert set(la) == set(lb)
    model.adapter.set_active(True)
    with torch.no_grad():
        c = model(batch)
    if name == "flow_i2p":
        assert not torch.allclose(c["img_feats_f"], b["img_feats_f"])
    else:
        assert set(model.loss(c, batch)) > set(lb)
