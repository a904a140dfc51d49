"""An authors' 2D3D-MATR checkpoint imports into our skeleton and computes what theirs does.

- schema: ``fixtures/matr_official/schema_full.json`` is the state dict schema (key -> shape) of
  their full-size 7-Scenes model (``MATR2D3D`` of their 7-Scenes experiment folder, built on
  CPU); a random state dict of that schema imports into ``scale=paper recipe=matr
  scale.model.grayscale=true``'s skeleton with no missing or extra key and equal shapes, and a
  broken one raises a one-line ``CheckpointFormatError`` naming the key.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from oca_bench.config.compose import compose
from oca_bench.models.importers import (
    IMPORTERS,
    CheckpointFormatError,
    import_state_dict,
    load_foreign_checkpoint,
)
from oca_bench.models.skeleton import I2PSkeleton

FIXTURE = Path(__file__).parent / "fixtures" / "matr_official"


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
