"""The assembled skeleton at smoke / cpu scale, the paper config, OCA and adapter switches."""

import pytest
import torch
from torch import nn
from toy_batch import skeleton_kwargs

from oca_bench.models.baselines import BaselineAdapter
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca.layer import OCA


class ScaleOCA(nn.Module):
    """Parameter-free stand-in for the OCA layer: shifts the coarse features."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, x, y, x_mask=None, y_mask=None):
        self.calls += 1
        return x + 1.0, y - 1.0


@pytest.mark.parametrize("scale,nodes", [("smoke", 60), ("cpu", 252)])
def test_forward_shapes(scale, nodes, request):
    batch = request.getfixturevalue(f"{scale}_batch")
    kw = skeleton_kwargs(scale)
    model = I2PSkeleton(**kw)
    model.train()
    out = model(batch)
    H, W = batch["image"].shape[-2:]
    N, Nc = batch["points"].shape[0], batch["points_list"][3].shape[0]
    c, cf = kw["transformer_dim"], kw["fine_dim"]
    assert out["img_feats_f"].shape == (1, cf, H, W)
    assert out["pcd_feats_f"].shape == (N, cf)
    assert out["img_feats_c"].shape == (nodes, c) and out["pcd_feats_c"].shape == (Nc, c)
    assert out["coarse_dist"].shape == (nodes, Nc)
    assert out["img_node_mask"].shape == (nodes,) and out["pcd_node_mask"].shape == (Nc,)
    assert out["pcd_patch_idx"].shape == (Nc, min(kw["points_per_patch"], N))
    assert len(out["gt_node_img"]) > 0
    assert "corr_uv" not in out  # no matching while training
    terms = model.loss(out, batch)
    assert set(terms) >= {"loss", "coarse_loss", "fine_loss"}
    terms["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads), "every parameter gets a gradient"
    model.eval()
    with torch.no_grad():
        out = model(batch)
    C = out["corr_uv"].shape[0]
    assert out["corr_points"].shape == (C, 3) and out["corr_point_idx"].shape == (C,)
    assert out["coarse_img_idx"].shape == out["coarse_pcd_idx"].shape
    assert len(out["coarse_img_idx"]) > 0
    assert out["img_node_mask"][out["coarse_img_idx"]].all()
    assert out["pcd_node_mask"][out["coarse_pcd_idx"]].all()
    if C:
        assert (out["corr_uv"][:, 0] < W).all() and (out["corr_uv"][:, 1] < H).all()


def test_paper_config_builds():
    kw = skeleton_kwargs("paper")
    model = I2PSkeleton(**kw)
    assert model.image_backbone.enc1.conv.out_channels == 128
    assert model.image_backbone.coarse_dim == 512 and model.image_backbone.fine_dim == 128
    assert model.point_backbone.coarse_dim == 1024 and model.point_backbone.fine_dim == 128
    assert model.transformer.img_in_proj.in_features == 512
    assert model.transformer.pcd_in_proj.in_features == 1024
    assert model.transformer.dim == 256 and len(model.transformer.layers) == 6
    assert model.transformer.layers[0].attention.num_heads == 4
    assert model.coarse_grid == (24, 32) and model.num_levels == 3
    assert abs(model.point_backbone.enc1_1.conv.radius - 0.0625) < 1e-9
    # one tiny check at the paper's structure: the 24x32 grid gives 1008 nodes
    tokens = torch.randn(768, 256)
    assert model.pyramid(tokens, (24, 32))["img_feats_c"].shape == (1008, 256)


def test_oca_given_at_construction_changes_only_coarse_and_keeps_state(smoke_batch):
    kw = skeleton_kwargs("smoke")
    model = I2PSkeleton(**kw).eval()
    oca = ScaleOCA()
    with_layer = I2PSkeleton(**kw, oca=oca).eval()
    assert model.oca is None and with_layer.oca is oca
    assert dict(with_layer.named_children())["oca"] is oca  # an ordinary submodule
    assert not hasattr(with_layer, "set_oca")
    # no OCA tensors: a state dict loads strictly into the model with OCA and back
    assert list(with_layer.state_dict()) == list(model.state_dict())
    with_layer.load_state_dict(model.state_dict())
    model.load_state_dict(with_layer.state_dict())
    with torch.no_grad():
        base = model(smoke_batch, match=False)
        with_oca = with_layer(smoke_batch, match=False)
    assert oca.calls == 1
    torch.testing.assert_close(with_oca["img_feats_f"], base["img_feats_f"])
    torch.testing.assert_close(with_oca["img_feats_c"], base["img_feats_c"] + 1.0)
    torch.testing.assert_close(with_oca["pcd_feats_c"], base["pcd_feats_c"] - 1.0)
    assert not torch.allclose(with_oca["coarse_dist"], base["coarse_dist"])
    assert "oca_trace" not in with_oca and "oca_trace" not in base
    with pytest.raises(ValueError, match="no parameters"):
        I2PSkeleton(**kw, oca=nn.Linear(2, 2))


@pytest.mark.parametrize("trace", [False, True])
def test_oca_layer_output_and_trace_in_the_output_dict(smoke_batch, trace):
    kw = skeleton_kwargs("smoke")
    model = I2PSkeleton(**kw).eval()
    layer = OCA(T=3, trace=trace)
    with_layer = I2PSkeleton(**kw, oca=layer).eval()
    with_layer.load_state_dict(model.state_dict())
    with torch.no_grad():
        base = model(smoke_batch, match=False)
        out = with_layer(smoke_batch, match=False)
    want = layer.refine(base["img_feats_c"], base["pcd_feats_c"])
    assert torch.equal(out["img_feats_c"], want["x"]) and torch.equal(out["pcd_feats_c"], want["y"])
    if trace:
        assert out["oca_trace"] == want["trace"] and len(out["oca_trace"]) == 4  # k = 0..T
        assert set(out["oca_trace"][0]) == {"entropy", "top1", "y_sparsity", "y_block", "rho_block"}
    else:
        assert "oca_trace" not in out


class DoubleCoarse(BaselineAdapter):
    name = "test_double_coarse"

    def __init__(self, **dims):
        super().__init__(**dims)
        self.w = nn.Parameter(torch.ones(()))

    def coarse_features(self, out):
        out["img_feats_c"] = out["img_feats_c"] * 2.0 * self.w
        return out

    def extra_losses(self, out, batch):
        return {"w_loss": (self.w - 2.0) ** 2}


def test_adapter_hooks_and_inactive_switch(smoke_batch):
    kw = skeleton_kwargs("smoke")
    adapter = DoubleCoarse(fine_dim=kw["fine_dim"], coarse_dim=kw["transformer_dim"])
    model = I2PSkeleton(**kw, adapter=adapter).train()
    out = model(smoke_batch)
    terms = model.loss(out, smoke_batch)
    assert torch.isclose(terms["w_loss"], torch.tensor(1.0))
    total = terms["coarse_loss"] + terms["fine_loss"] + terms["w_loss"]
    assert torch.isclose(terms["loss"], total)
    adapter.set_active(False)
    out2 = model(smoke_batch)
    assert "w_loss" not in model.loss(out2, smoke_batch)
    torch.testing.assert_close(out["img_feats_c"].detach(), 2 * out2["img_feats_c"].detach())


def test_grayscale_and_bad_batch(smoke_batch):
    model = I2PSkeleton(**{**skeleton_kwargs("smoke"), "grayscale": True}).eval()
    assert model.image_backbone.in_channels == 1
    img = model.prepare_image(smoke_batch["image"])
    w = torch.tensor([0.2125, 0.7154, 0.0721]).view(1, 3, 1, 1)
    grey = (smoke_batch["image"] * w).sum(1, keepdim=True)
    torch.testing.assert_close(img, grey - grey.mean())
    with pytest.raises(KeyError, match="points_list"):
        model({k: v for k, v in smoke_batch.items() if k != "points_list"})


@pytest.mark.parametrize("kind", ["infonce", "circle"])
def test_fine_patch_loss_through_the_skeleton(smoke_batch, kind):
    kw = skeleton_kwargs("smoke")
    loss = {**kw.get("loss", {}), "fine_patches": {"kind": kind, "max_patches": 8}}
    model = I2PSkeleton(**{**kw, "loss": loss}).train()
    out = model(smoke_batch)
    terms = model.loss(out, smoke_batch)
    assert torch.isfinite(terms["fine_loss"]) and float(terms["fine_loss"]) > 0
    assert 0.0 <= float(terms["fine_recall"]) <= 1.0
    terms["fine_loss"].backward()
    assert model.image_backbone.out_proj.weight.grad.abs().sum() > 0
    assert model.point_backbone.out_proj.weight.grad.abs().sum() > 0
