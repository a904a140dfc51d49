"""Real batches for a scale (the benchmarks' input): generated, paired, calibrated, collated."""

import torch

from oca_bench.bench import scale_config
from oca_bench.data.sample import sample_batches

CONTRACT = {
    "image",
    "depth_m",
    "K",
    "points",
    "feats",
    "T_cam_cloud",
    "scene",
    "pair_id",
    "overlap",
    "gt_corr_uv",
    "gt_corr_idx",
    "points_list",
    "neighbors_list",
    "subsampling_list",
    "upsampling_list",
}


def test_scale_config_is_the_composed_scale():
    cfg = scale_config("smoke")
    assert cfg["name"] == "smoke"
    assert cfg["model"]["base_voxel_m"] == cfg["data"]["base_voxel_m"]  # interpolations resolved
    assert "pnp_method" in cfg["eval"]  # the scale's recipe is merged in
    cfg["data"]["image_hw"] = [1, 1]
    assert scale_config("smoke")["data"]["image_hw"] == [48, 64]  # callers get their own copy


def test_sample_batches_are_test_pairs_collated_by_the_data_layer(tmp_path):
    cfg = scale_config("smoke")
    data = cfg["data"]
    batches = sample_batches(cfg, 2, seed=0, cache_dir=tmp_path)
    assert len(batches) == 2 and batches[0]["pair_id"] != batches[1]["pair_id"]
    for b in batches:
        assert set(b) == CONTRACT
        assert "seq-02" in b["pair_id"]  # the test sequence of 7-Scenes' split
        assert tuple(b["image"].shape) == (1, 3, *data["image_hw"])
        assert 0 < len(b["points"]) <= data["max_points"] and len(b["gt_corr_uv"]) > 0
        assert len(b["points_list"]) == data["num_stages"]
        assert b["points_list"][0] is b["points"]
    # cached: a second call reads the same data back and collates the same batches
    again = sample_batches(cfg, 2, seed=0, cache_dir=tmp_path)
    for a, b in zip(batches, again):
        assert a["pair_id"] == b["pair_id"]
        for key in ("image", "points", "gt_corr_idx"):
            assert torch.equal(a[key], b[key])
        assert all(torch.equal(x, y) for x, y in zip(a["neighbors_list"], b["neighbors_list"]))
