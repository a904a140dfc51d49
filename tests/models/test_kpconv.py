"""KPConv and the point backbone against literal per-point loops."""

import math

import numpy as np
import torch

from oca_bench.models.kpconv import KPConv, KPResidualBlock, kernel_disposition
from oca_bench.models.point_backbone import PointBackbone
from oca_bench.models.point_ops import knn_interpolate, max_pool


def _random_graph(nq=7, ns=11, h=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    s_points = torch.rand(ns, 3, generator=g, dtype=torch.float64) * 0.2
    q_points = s_points[:nq] + 0.01 * torch.randn(nq, 3, generator=g, dtype=torch.float64)
    nb = torch.randint(0, ns + 1, (nq, h), generator=g)  # includes padding index ns
    nb[:, 0] = torch.arange(nq)
    return q_points, s_points, nb


def test_kernel_points_have_centre_and_spread():
    kp = kernel_disposition(15)
    assert kp.shape == (15, 3)
    assert np.allclose(kp[0], 0.0)
    r = np.linalg.norm(kp[1:], axis=1)
    assert abs(r.mean() - 0.66) < 1e-9 and r.max() < 1.0
    d = np.linalg.norm(kp[:, None] - kp[None], axis=-1) + np.eye(15) * 9
    assert d.min() > 0.2  # spread out, no two kernel points collapse


def test_kpconv_matches_literal_loop():
    q, s, nb = _random_graph()
    conv = KPConv(4, 6, radius=0.1, sigma=0.08).double()
    torch.nn.init.normal_(conv.bias)
    feats = torch.randn(s.shape[0], 4, dtype=torch.float64)
    feats[3] = -feats[3].abs()  # a neighbour with feature sum <= 0 is not counted
    out = conv(feats, q, s, nb)
    kp, W, b = conv.kernel_points.double(), conv.weights, conv.bias
    ref = torch.zeros(q.shape[0], 6, dtype=torch.float64)
    for i in range(q.shape[0]):
        acc = torch.zeros(6, dtype=torch.float64)
        count = 0
        for j in nb[i].tolist():
            if j == s.shape[0]:
                continue  # padding: far away, zero features
            if feats[j].sum() > 0:
                count += 1
            for k in range(kp.shape[0]):
                dist = torch.linalg.norm(s[j] - q[i] - kp[k])
                w = max(0.0, 1.0 - float(dist) / conv.sigma)
                acc += w * (feats[j] @ W[k])
        ref[i] = acc / max(count, 1) + b
    torch.testing.assert_close(out, ref)


def test_max_pool_and_knn_interpolate_match_loops():
    q, s, nb = _random_graph(seed=1)
    f = torch.randn(s.shape[0], 3, dtype=torch.float64)
    mp = max_pool(f, nb)
    fi = knn_interpolate(f, q, s, nb)
    for i in range(q.shape[0]):
        rows = [f[j] if j < s.shape[0] else torch.zeros(3, dtype=torch.float64) for j in nb[i]]
        torch.testing.assert_close(mp[i], torch.stack(rows).max(0).values)
        valid = [j for j in nb[i].tolist() if j < s.shape[0]]
        w = torch.tensor([1.0 / (float(((s[j] - q[i]) ** 2).sum()) + 1e-8) for j in valid])
        w = (w / w.sum()).double()
        torch.testing.assert_close(fi[i], (w[:, None] * f[valid]).sum(0), rtol=1e-6, atol=1e-9)


def test_residual_block_shapes_and_grad():
    q, s, nb = _random_graph(nq=5, ns=9)
    blk = KPResidualBlock(8, 16, radius=0.1, sigma=0.08, strided=True).double()
    x = torch.randn(9, 8, dtype=torch.float64, requires_grad=True)
    y = blk(x, q, s, nb)
    assert y.shape == (5, 16)
    y.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_point_backbone_shapes_smoke(smoke_batch):
    b = smoke_batch
    pb = PointBackbone(input_dim=1, init_dim=8, fine_dim=16, init_radius=0.125, init_sigma=0.1)
    out = pb(
        b["feats"],
        b["points_list"],
        b["neighbors_list"],
        b["subsampling_list"],
        b["upsampling_list"],
    )
    assert out["fine"].shape == (b["points"].shape[0], 16)
    assert out["coarse"].shape == (b["points_list"][3].shape[0], 128)
    assert torch.isfinite(out["fine"]).all()


def test_paper_channels():
    pb = PointBackbone(input_dim=1, init_dim=64, fine_dim=128)
    assert pb.coarse_dim == 1024
    assert pb.enc1_1.conv.weights.shape == (15, 1, 64)
    assert pb.enc4_3.conv.conv.weights.shape == (15, 256, 256)
    assert pb.dec3.mlp.in_features == 1536 and pb.dec1.mlp.in_features == 384
    assert math.isclose(pb.enc1_1.conv.radius, 0.0625) and math.isclose(pb.enc1_1.conv.sigma, 0.05)
    assert math.isclose(pb.enc4_2.conv.conv.radius, 0.5)
