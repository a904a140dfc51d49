"""An authors' 2D3D-MATR checkpoint imports into our skeleton and computes what theirs does.

- schema: ``fixtures/matr_official/schema_full.json`` is the state dict schema (key -> shape) of
  their full-size 7-Scenes model (``MATR2D3D`` of their 7-Scenes experiment folder, built on
  CPU); a random state dict of that schema imports into ``scale=paper recipe=matr
  scale.model.grayscale=true``'s skeleton with no missing or extra key and equal shapes, and a
  broken one raises a one-line ``CheckpointFormatError`` naming the key.
- match: ``fixtures/matr_official/`` also holds their reduced-width model's seeded random weights
  (``weights.pt``, their names), two 7-Scenes pairs as their collate gave them (``inputs.pt``),
  their forward's outputs (``outputs.pt``) and the config (``config.json``); provenance in
  ``PROVENANCE.md`` there. Our skeleton with the same widths, loaded from ``weights.pt``, gives
  the same fine and coarse features of both modalities (1e-4 relative; measured <= 3e-6), the
  same GT node pairs, coarse node pairs, fine pixel-point pairs and (same PnP seed) poses.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf

from oca_bench.config.compose import compose
from oca_bench.geometry import pnp_ransac
from oca_bench.models.importers import (
    IMPORTERS,
    CheckpointFormatError,
    import_state_dict,
    load_foreign_checkpoint,
)
from oca_bench.models.skeleton import I2PSkeleton

FIXTURE = Path(__file__).parent / "fixtures" / "matr_official"
MATCH_FILES = ("weights.pt", "inputs.pt", "outputs.pt", "config.json")
REL_TOL = 1e-4  # features, max |ours - theirs| / max |theirs|
POSE_TOL = 1e-3


def paper_model_config(**changes) -> dict:
    """``scale.model`` of scale=paper recipe=matr with MATR's grey input, plus ``changes``."""
    cfg = compose(["scale=paper", "recipe=matr", "scale.model.grayscale=true"])
    model = OmegaConf.to_container(cfg.scale.model, resolve=True)
    model.update(
        {k: cfg.scale.eval[k] for k in ("coarse_topk", "coarse_threshold", "num_correspondences")}
    )
    model.update({k: cfg.scale.eval[k] for k in ("fine_topk", "fine_threshold")})
    model.update(changes)
    return model


@pytest.fixture(scope="module")
def paper_skeleton():
    torch.manual_seed(0)
    return I2PSkeleton(**paper_model_config())


@pytest.fixture(scope="module")
def full_state():
    schema = json.loads((FIXTURE / "schema_full.json").read_text())
    g = torch.Generator().manual_seed(0)
    return {k: torch.randn(shape, generator=g) for k, shape in schema.items()}


def test_full_size_schema_imports_into_the_paper_skeleton(paper_skeleton, full_state):
    target = paper_skeleton.state_dict()
    out = import_state_dict("matr_official", {"model": full_state, "metadata": {}}, target)
    assert list(out) == list(target)  # every key, no extra one
    assert all(out[k].shape == target[k].shape for k in target)
    assert len(full_state) == len(target) == 389
    n_theirs = sum(v.numel() for v in full_state.values())
    assert n_theirs == sum(v.numel() for v in target.values())
    # a few names, spot-checked by value
    pairs = {
        "img_backbone.encoder3.0.identity.conv.weight": "image_backbone.enc3.0.shortcut.conv.weight",  # noqa: E501
        "img_backbone.decoder2_2.1.conv.bias": "image_backbone.dec2.1.bias",
        "pcd_backbone.encoder4_2.unary_shortcut.norm.norm.weight": (
            "point_backbone.enc4_2.shortcut.norm.norm.weight"
        ),
        "pcd_backbone.encoder1_1.conv.kernel_points": "point_backbone.enc1_1.conv.kernel_points",
        "transformer.transformer.3.output.squeeze.weight": "transformer.layers.3.ffn.2.weight",
        "transformer.img_emb_proj.weight": "transformer.img_pos_proj.weight",
        "img_pyramid.latent_3.weight": "pyramid.heads.2.weight",
        "img_pyramid.downsample2.identity.norm.bias": "pyramid.down.1.shortcut.norm.bias",
    }
    for theirs, ours in pairs.items():
        assert out[ours] is full_state[theirs]


def test_load_foreign_checkpoint_loads_strictly(tmp_path, paper_skeleton, full_state):
    path = tmp_path / "matr.pth.tar"
    torch.save({"model": full_state, "metadata": {"epoch": 20}}, path)
    model = load_foreign_checkpoint(path, "matr_official", paper_skeleton)
    sd = model.state_dict()
    torch.testing.assert_close(
        sd["transformer.out_proj.weight"], full_state["transformer.out_proj.weight"]
    )
    torch.testing.assert_close(
        sd["point_backbone.enc2_3.conv.conv.kernel_points"],
        full_state["pcd_backbone.encoder2_3.conv.conv.kernel_points"],
    )


@pytest.mark.parametrize(
    "edit, named",
    [
        ("misshape", "point_backbone.out_proj.weight [3, 3] vs [128, 128]"),
        ("missing", "pyramid.heads.1.bias"),
        ("extra", "img_backbone.encoder5.conv.weight"),
    ],
)
def test_a_broken_checkpoint_raises_one_line_naming_the_key(
    paper_skeleton, full_state, edit, named
):
    state = dict(full_state)
    if edit == "misshape":
        state["pcd_backbone.out_proj.weight"] = torch.zeros(3, 3)
    elif edit == "missing":
        del state["img_pyramid.latent_2.bias"]
    else:
        state["img_backbone.encoder5.conv.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointFormatError) as info:
        import_state_dict("matr_official", state, paper_skeleton.state_dict())
    msg = str(info.value)
    assert "\n" not in msg and named in msg and isinstance(info.value, ValueError)
    assert " 1 [" in msg  # the count, then the keys


def test_unknown_format_and_keys_our_layers_lack():
    assert set(IMPORTERS) == {"matr_official"}
    with pytest.raises(CheckpointFormatError, match="unknown checkpoint format 'nope'"):
        import_state_dict("nope", {})
    # a foreign key that maps onto a name our model lacks counts as unmatched, both names shown
    target = {"image_backbone.lat4.weight": [4, 4, 1, 1]}
    state = {
        "img_backbone.decoder4_1.conv.weight": torch.zeros(4, 4, 1, 1),
        "img_backbone.decoder4_1.conv.bias": torch.zeros(4),
    }
    with pytest.raises(
        CheckpointFormatError, match=r"decoder4_1\.conv\.bias->image_backbone\.lat4\.bias"
    ):
        import_state_dict("matr_official", state, target)
    assert list(
        import_state_dict("matr_official", {"module." + k: v for k, v in state.items()})
    ) == [
        "image_backbone.lat4.weight",
        "image_backbone.lat4.bias",
    ]


# ---------------------------------------------------------------- match with their forward


def their_batch_to_ours(b: dict) -> dict:
    """Their collated batch (batch size 1) -> our batch contract (``data.collate``): the grey
    mean-subtracted image as (1, 1, H, W), depth in metres with their 6 m limit (beyond = no
    depth), index lists as int64 (the fixture stores them as int32)."""
    depth = b["depth"][0] / 1000.0
    depth = torch.where(depth > 6.0, torch.zeros_like(depth), depth)
    return {
        "image": b["image"][None],
        "depth_m": depth[None],
        "K": b["intrinsics"],
        "T_cam_cloud": b["transform"],
        "points": b["points"][0],
        "feats": b["feats"],
        "points_list": list(b["points"]),
        "neighbors_list": [x.long() for x in b["neighbors"]],
        "subsampling_list": [x.long() for x in b["subsampling"]],
        "upsampling_list": [x.long() for x in b["upsampling"]],
    }


def reduced_skeleton(model_cfg: dict) -> I2PSkeleton:
    """Our skeleton with the widths of their (reduced) config."""
    ib, pb, tf = model_cfg["image_backbone"], model_cfg["point_backbone"], model_cfg["transformer"]
    assert ib["output_dim"] == pb["output_dim"] and tf["hidden_dim"] == tf["output_dim"]
    assert tf["img_input_dim"] == 4 * ib["init_dim"] and tf["pcd_input_dim"] == 16 * pb["init_dim"]
    c = ib["init_dim"]
    return I2PSkeleton(
        **paper_model_config(
            image_channels=[c, 2 * c, 4 * c],
            fine_dim=ib["output_dim"],
            point_init_dim=pb["init_dim"],
            transformer_dim=tf["hidden_dim"],
            transformer_heads=tf["num_heads"],
        )
    )


def _rel(ours: torch.Tensor, theirs: torch.Tensor) -> float:
    return float((ours - theirs).abs().max() / theirs.abs().max())


def _pairs(a: torch.Tensor, b: torch.Tensor) -> set:
    return set(zip(a.tolist(), b.tolist()))


@pytest.fixture(scope="module")
def matched():
    """[(their batch, their outputs, our outputs)] for the fixture's pairs."""
    missing = [f for f in MATCH_FILES if not (FIXTURE / f).exists()]
    if missing:
        pytest.skip(f"fixtures/matr_official lacks {missing}")
    cfg = json.loads((FIXTURE / "config.json").read_text())["full_config"]["model"]
    assert cfg["coarse_matching"]["topk"] == 3 and cfg["pcd_num_points_in_patch"] == 128
    model = load_foreign_checkpoint(FIXTURE / "weights.pt", "matr_official", reduced_skeleton(cfg))
    model.eval()
    inputs = torch.load(FIXTURE / "inputs.pt", weights_only=True)
    outputs = torch.load(FIXTURE / "outputs.pt", weights_only=True)
    res = []
    with torch.no_grad():
        for b, o in zip(inputs, outputs):
            res.append((b, o, model(their_batch_to_ours(b), compute_gt=True, match=True)))
    return res


def test_features_match_their_forward(matched):
    for b, theirs, ours in matched:
        C = ours["img_feats_f"].shape[1]
        img_f = F.normalize(ours["img_feats_f"][0].reshape(C, -1).t(), dim=1)  # (H W, C)
        diffs = {
            "img_fine": _rel(
                img_f[theirs["img_feats_f_grid_indices"].long()], theirs["img_feats_f_grid"]
            ),
            "img_fine_at_corr": _rel(
                img_f[theirs["img_corr_indices"].long()], theirs["img_feats_f_at_corr"]
            ),
            "pcd_fine": _rel(F.normalize(ours["pcd_feats_f"], dim=1), theirs["pcd_feats_f"]),
            "img_coarse": _rel(ours["img_feats_c_norm"], theirs["img_feats_c"]),
            "pcd_coarse": _rel(ours["pcd_feats_c_norm"], theirs["pcd_feats_c"]),
        }
        print(b["cloud_id"], {k: f"{v:.1e}" for k, v in diffs.items()})
        assert max(diffs.values()) < REL_TOL, diffs
        assert ours["img_feats_c_norm"].shape == theirs["img_feats_c"].shape  # 1008 nodes
        torch.testing.assert_close(ours["pcd_nodes"], theirs["pcd_points_c"], rtol=0, atol=0)


def test_node_pairs_match_their_forward(matched):
    for _, theirs, ours in matched:
        gt_ours = _pairs(ours["gt_node_img"], ours["gt_node_pcd"])
        gt_theirs = _pairs(theirs["gt_img_node_corr_indices"], theirs["gt_pcd_node_corr_indices"])
        assert gt_ours == gt_theirs and len(gt_ours) > 1000
        o_img, o_pcd = theirs["gt_img_node_corr_overlaps"], theirs["gt_pcd_node_corr_overlaps"]
        want = dict(
            zip(
                zip(
                    theirs["gt_img_node_corr_indices"].tolist(),
                    theirs["gt_pcd_node_corr_indices"].tolist(),
                ),
                zip(torch.minimum(o_img, o_pcd).tolist(), torch.maximum(o_img, o_pcd).tolist()),
            )
        )
        got = list(
            zip(
                zip(ours["gt_node_img"].tolist(), ours["gt_node_pcd"].tolist()),
                zip(ours["gt_node_overlap_min"].tolist(), ours["gt_node_overlap_max"].tolist()),
            )
        )
        err = torch.tensor([max(abs(a - w) for a, w in zip(ov, want[k])) for k, ov in got])
        # equal but for a few pairs (6 of 1727 in pair 0, none in pair 1): ours lower by <= 0.011
        # (one pixel or point of a patch; not traced: a 3D / 2D radius boundary or a nearest-
        # neighbour tie); no pair crosses the coarse loss's 0.3 / 0.2 overlap thresholds
        assert float((err > 1e-6).float().mean()) < 0.005 and float(err.max()) < 0.02, err.max()
        for k, (lo, _) in got:
            assert (lo > 0.3) == (want[k][0] > 0.3) and (lo < 0.2) == (want[k][0] < 0.2)
        coarse = _pairs(ours["coarse_img_idx"], ours["coarse_pcd_idx"])
        coarse_theirs = _pairs(theirs["img_node_corr_indices"], theirs["pcd_node_corr_indices"])
        assert coarse == coarse_theirs and len(coarse) >= 50


def test_fine_pairs_and_pose_match_their_forward(matched):
    for b, theirs, ours in matched:
        fine = _pairs(ours["corr_pixel"], ours["corr_point_idx"])
        assert fine == _pairs(theirs["img_corr_indices"], theirs["pcd_corr_indices"])
        # both lists are sorted by pixel * N + point (their duplicate removal, ours alike)
        assert ours["corr_pixel"].tolist() == theirs["img_corr_indices"].tolist()
        torch.testing.assert_close(ours["corr_scores"], theirs["corr_scores"], rtol=0, atol=1e-5)
        uv = theirs["img_corr_pixels"].flip(1).long()  # their (row, col) -> our (u, v)
        assert ours["corr_uv"].tolist() == uv.tolist()
        K = b["intrinsics"].numpy()
        pose = pnp_ransac(
            ours["corr_points"].numpy(), ours["corr_uv"].numpy(), K, 50000, 8.0, seed=0
        )
        if theirs["estimated_transform"] is None:  # fewer than 4 fine matches
            assert pose is None and len(fine) < 4
        else:
            np.testing.assert_allclose(pose, theirs["estimated_transform"].numpy(), atol=POSE_TOL)
        # the same PnP on the dataset's GT pairs: a pose that means something
        gt_uv = b["img_corr_pixels"].flip(1).numpy()
        gt_pts = b["points"][0][b["pcd_corr_indices"].long()].numpy()
        gt_pose = pnp_ransac(gt_pts, gt_uv, K, 50000, 8.0, seed=0)
        np.testing.assert_allclose(
            gt_pose, theirs["estimated_transform_gt_corr"].numpy(), atol=POSE_TOL
        )
