"""All four added baselines through the real I2PSkeleton at smoke scale: forward, loss, backward,
matching, with and without OCA, and the two-stage switch."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from oca_bench.models.baselines.common import count_parameters
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca import OCA

H, W, F_PX = 48, 64, 100.0
GRID = (4, 8)
SMALL = dict(
    image_channels=(8, 16, 32),
    fine_dim=16,
    point_init_dim=4,
    transformer_dim=32,
    transformer_heads=4,
    coarse_grid=GRID,
    num_levels=3,
)
ADAPTER_KW = {"ldf_i2p": {"min_detected": 10}, "bridge": {}, "ca_i2p": {}, "flow_i2p": {}}


def _grid_sub(p, vs):
    origin = np.floor(p.min(0) / vs) * vs
    _, inv = np.unique(np.floor((p - origin) / vs).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    sums = np.zeros((inv.max() + 1, 3))
    np.add.at(sums, inv, p)
    return sums / np.bincount(inv)[:, None]


def _radius(q, s, r, k):
    _, idx = cKDTree(s).query(q, k=k, distance_upper_bound=r)
    return torch.as_tensor(np.asarray(idx).reshape(len(q), k), dtype=torch.long)


def _batch(seed=0):
    """A wavy surface seen by a 48x64 camera; the cloud = its back-projected pixels (own frame)."""
    rng = np.random.default_rng(seed)
    K = np.array([[F_PX, 0, W / 2], [0, F_PX, H / 2], [0, 0, 1]])
    vv, uu = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    depth = 2.0 + 0.3 * np.sin(uu / 7.0) * np.cos(vv / 5.0)
    rgb = np.stack([np.sin(uu / 4.0) * 0.5 + 0.5, (vv % 12 < 6) * 1.0, (uu % 16 < 8) * 1.0])
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    z = depth.ravel()
    cam = np.stack([(uv[:, 0] - K[0, 2]) * z / F_PX, (uv[:, 1] - K[1, 2]) * z / F_PX, z], 1)
    T = np.eye(4)
    T[:3, 3] = rng.normal(0, 0.05, 3)
    pts0 = cam - T[:3, 3]
    keep = rng.choice(len(pts0), 1024, replace=False)
    pts0, corr_uv = pts0[keep], uv[keep]
    pl, limits = [pts0], [24, 24, 24, 24]
    for i in range(1, 4):
        pl.append(_grid_sub(pl[-1], 0.025 * 2**i))
    r = [0.0625 * 2**i for i in range(4)]
    batch = {
        "image": torch.as_tensor(rgb, dtype=torch.float32)[None],
        "depth_m": torch.as_tensor(depth, dtype=torch.float32)[None],
        "K": torch.as_tensor(K, dtype=torch.float32),
        "points": torch.as_tensor(pts0, dtype=torch.float32),
        "feats": torch.ones(len(pts0), 1),
        "T_cam_cloud": torch.as_tensor(T, dtype=torch.float32),
        "gt_corr_uv": torch.as_tensor(corr_uv[:300], dtype=torch.long),
        "gt_corr_idx": torch.arange(300),
        "points_list": [torch.as_tensor(p, dtype=torch.float32) for p in pl],
        "neighbors_list": [_radius(pl[i], pl[i], r[i], limits[i]) for i in range(4)],
        "subsampling_list": [_radius(pl[i + 1], pl[i], r[i], limits[i]) for i in range(3)],
        "upsampling_list": [_radius(pl[i], pl[i + 1], 2 * r[i], limits[i + 1]) for i in range(3)],
        "scene": "wave",
        "pair_id": "0",
        "overlap": 1.0,
    }
    return batch


@pytest.fixture(scope="module")
def batch():
    return _batch()


def _model(name):
    torch.manual_seed(0)
    return I2PSkeleton(adapter=name, adapter_kwargs=ADAPTER_KW[name], **SMALL)


EXTRA = {
    "flow_i2p": set(),
    "bridge": {"bridge/entropy_hinge", "bridge/domain"},
    "ca_i2p": {"ca_i2p/cmcf"},
    "ldf_i2p": {"ldf/key", "ldf/kp_circle"},
}


@pytest.mark.parametrize("name", sorted(EXTRA))
@pytest.mark.parametrize("with_oca", [False, True])
def test_train_step_and_matching(batch, name, with_oca):
    model = _model(name)
    assert model.adapter.name == name and count_parameters(model.adapter) >= 0
    if with_oca:
        model.set_oca(OCA())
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
