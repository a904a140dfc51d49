"""Flow-I2P: C-flow layer shapes, the covariance attention and the Euler update rule."""

import pytest
import torch
import torch.nn.functional as F

from oca_bench.models.baselines import build_adapter
from oca_bench.models.baselines.flow_i2p import CFlowLayer, FlowI2PAdapter


def literal_cflow(x_img, x_pcd, z_img, z_pcd, tau, eps, self_term=True):
    """(C, n) matrices; explicit inverse in float64, torch.cov, as in docs/reference.md B1."""
    c = z_img.shape[0]
    zi, zp = z_img.double(), z_pcd.double()
    s_i, s_p = torch.cov(zi), torch.cov(zp)
    eye = torch.eye(c, dtype=torch.float64)
    yi = F.softmax(s_p @ torch.linalg.inv(s_i + eps * eye) / c, 1) @ zi
    yp = F.softmax(s_i @ torch.linalg.inv(s_p + eps * eye) / c, 1) @ zp
    if self_term:
        yi = 0.5 * (yi + F.softmax(s_i @ s_i.T / c, 1) @ zi)
        yp = 0.5 * (yp + F.softmax(s_p @ s_p.T / c, 1) @ zp)
    return (1 - tau) * x_img.double() + tau * yi, (1 - tau) * x_pcd.double() + tau * yp


@pytest.mark.parametrize("self_term", [True, False])
def test_cflow_matches_literal_update(self_term):
    torch.manual_seed(0)
    c, h, w, n = 8, 6, 7, 50
    layer = CFlowLayer(c, tau=0.2, eps=1e-4, self_term=self_term).eval()
    with torch.no_grad():  # non-trivial BN statistics
        layer.img_proj[1].running_mean.uniform_(-0.2, 0.2)
        layer.img_proj[1].running_var.uniform_(0.5, 2.0)
    img = torch.randn(1, c, h, w)
    pcd = torch.randn(n, c)
    out_img, out_pcd = layer(img, pcd)
    assert out_img.shape == img.shape and out_pcd.shape == pcd.shape
    with torch.no_grad():
        z_img = layer.img_proj(img).flatten(2)[0]
        z_pcd = torch.relu(pcd @ layer.pcd_proj[0].weight.T + layer.pcd_proj[0].bias).T
    ref_img, ref_pcd = literal_cflow(img.flatten(2)[0], pcd.T, z_img, z_pcd, 0.2, 1e-4, self_term)
    torch.testing.assert_close(out_img.flatten(2)[0].double(), ref_img, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out_pcd.T.double(), ref_pcd, rtol=1e-4, atol=1e-5)


def test_cflow_tau_is_the_euler_step():
    torch.manual_seed(1)
    c = 4
    img, pcd = torch.randn(1, c, 5, 5), torch.randn(30, c)
    a, b = CFlowLayer(c, tau=0.2).eval(), CFlowLayer(c, tau=0.6).eval()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        ia, pa = a(img, pcd)
        ib, pb = b(img, pcd)
    # X' = (1 - tau) X + tau Y with the same Y: recover Y from both and compare
    torch.testing.assert_close((ia - 0.8 * img) / 0.2, (ib - 0.4 * img) / 0.6, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close((pa - 0.8 * pcd) / 0.2, (pb - 0.4 * pcd) / 0.6, rtol=1e-4, atol=1e-5)


def test_cflow_rejects_bad_shapes():
    layer = CFlowLayer(4)
    with pytest.raises(ValueError, match="img_f"):
        layer(torch.randn(1, 3, 4, 4), torch.randn(10, 4))
    with pytest.raises(ValueError, match="pcd_f"):
        layer(torch.randn(1, 4, 4, 4), torch.randn(10, 5))
    with pytest.raises(ValueError, match="tau"):
        CFlowLayer(4, tau=0.0)


def test_adapter_stacks_layers_and_backprops():
    torch.manual_seed(2)
    ad = build_adapter("flow_i2p", fine_dim=8, coarse_dim=16, coarse_grid=(3, 4), num_levels=3)
    assert isinstance(ad, FlowI2PAdapter) and len(ad.layers) == 4
    assert ad.schedule == "two_stage" and ad.label == "Flow-I2P"
    img = torch.randn(1, 8, 6, 8, requires_grad=True)
    pcd = torch.randn(40, 8, requires_grad=True)
    out = ad.fine_features({"img_feats_f": img, "pcd_feats_f": pcd})
    # composition of the four layers, applied by hand
    ri, rp = img, pcd
    for layer in ad.layers:
        ri, rp = layer(ri, rp)
    torch.testing.assert_close(out["img_feats_f"], ri)
    torch.testing.assert_close(out["pcd_feats_f"], rp)
    (out["img_feats_f"].square().mean() + out["pcd_feats_f"].square().mean()).backward()
    assert img.grad is not None and pcd.grad is not None
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in ad.parameters())


def test_channel_cov_backward_is_autograd_s_of_torch_cov():
    from oca_bench.models.baselines.common import channel_cov

    torch.manual_seed(3)
    z = torch.randn(5, 40, dtype=torch.float64, requires_grad=True)
    torch.testing.assert_close(channel_cov(z), torch.cov(z))
    g = torch.randn(5, 5, dtype=torch.float64)  # not symmetric: both halves of G count
    (got,) = torch.autograd.grad(channel_cov(z), z, g)
    (want,) = torch.autograd.grad(torch.cov(z), z, g)
    torch.testing.assert_close(got, want)
    assert torch.autograd.gradcheck(channel_cov, (z,))


@pytest.mark.parametrize("self_term", [True, False])
def test_cflow_gradients_match_the_literal_update(self_term):
    """Training mode (batch statistics): the layer's input and parameter gradients against
    autograd through the literal update in float64, on a float64 copy of the layer."""
    import copy

    torch.manual_seed(4)
    c, h, w, n = 8, 6, 7, 50
    layer = CFlowLayer(c, tau=0.2, eps=1e-4, self_term=self_term).train()
    twin = copy.deepcopy(layer).double()
    img = torch.randn(1, c, h, w, requires_grad=True)
    pcd = torch.randn(n, c, requires_grad=True)
    out_img, out_pcd = layer(img, pcd)
    g_img, g_pcd = torch.randn_like(out_img), torch.randn_like(out_pcd)
    torch.autograd.backward((out_img, out_pcd), (g_img, g_pcd))

    img_d = img.detach().double().requires_grad_()
    pcd_d = pcd.detach().double().requires_grad_()
    z_img = twin.img_proj(img_d).flatten(2)[0]
    z_pcd = twin.pcd_proj(pcd_d).T
    ref_img, ref_pcd = literal_cflow(
        img_d.flatten(2)[0], pcd_d.T, z_img, z_pcd, 0.2, 1e-4, self_term
    )
    torch.autograd.backward((ref_img, ref_pcd), (g_img.double().flatten(2)[0], g_pcd.double().T))

    torch.testing.assert_close(img.grad.double(), img_d.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(pcd.grad.double(), pcd_d.grad, rtol=1e-4, atol=1e-5)
    for (name, p), q in zip(layer.named_parameters(), twin.parameters()):
        # the conv bias before BN has a zero gradient up to rounding (BN removes it)
        torch.testing.assert_close(p.grad.double(), q.grad, rtol=1e-4, atol=1e-5, msg=name)
