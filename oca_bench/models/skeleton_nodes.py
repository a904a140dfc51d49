"""The skeleton's node bookkeeping of one pair: node masks and point patches, GT node pairs (the
coarse loss's input), and the OCA slot. Used by ``skeleton.I2PSkeleton.forward``; each function
takes the skeleton's output dict ``out`` (keys as in ``baselines/base.py``) and returns the keys
it adds, documented with their shapes.
"""

from __future__ import annotations

import torch
from torch import nn

from oca_bench.models.patches import (
    gt_node_correspondences,
    image_node_mask,
    point_to_node_partition,
)


class PairMemo:
    """What the skeleton derives from one pair alone, kept for the later passes over that
    pair: :meth:`I2PSkeleton.encode <oca_bench.models.skeleton.I2PSkeleton.encode>` stores its
    image patches, node partition and GT node pairs here under the sizes and radii that made
    them (never anything the weights decide), and a later encoding with the same settings
    reuses them. The evaluation batch cache (``oca_bench.run.batch_cache``) puts one into each
    batch it keeps; a batch without one (training, a plain loader) derives them every time.

    A plain object, neither a mapping nor a sequence nor a dataclass, and without ``to``:
    Lightning's batch transfer passes it on as it is instead of copying it, so what one pass
    stores the next one finds."""

    def __init__(self):
        self._kept: dict[tuple, dict] = {}
        self.hits = 0  # lookups served, for tests

    def get(self, key: tuple) -> dict | None:
        got = self._kept.get(key)
        if got is not None:
            self.hits += 1
        return got

    def put(self, key: tuple, value: dict) -> None:
        self._kept[key] = value

    def __repr__(self) -> str:
        return f"PairMemo({len(self._kept)} kept, {self.hits} hits)"


def node_partition(
    out: dict,
    depth_m: torch.Tensor | None,
    points_per_patch: int,
    min_node_size: int,
) -> dict:
    """Which nodes are usable, and the points of each point node.

    Reads ``out``: "points_f" (N, 3), "pcd_nodes" (Nc, 3), "img_patches" (per level (N_l, P_l)
    flat pixel ids), "img_feats_c" (N_img, d). ``depth_m``: (1, 1, H, W) or (H, W) depth, or
    None (every image node kept).

    Returns:
        img_node_mask (N_img,) bool: the node's patch has a pixel with depth;
        pcd_patch_idx (Nc, k) int64: the node's nearest ``points_per_patch`` points (padded
            with N), pcd_patch_mask (Nc, k) bool;
        pcd_node_size (Nc,) int64: points assigned to the node;
        pcd_node_mask (Nc,) bool: node size > ``min_node_size``.
    """
    points, patches = out["points_f"], out["img_patches"]
    if depth_m is not None:
        H, W = out["image"].shape[-2:]
        img_mask = image_node_mask(depth_m.reshape(H, W), patches)
    else:
        img_mask = torch.ones(out["img_feats_c"].shape[0], dtype=torch.bool, device=points.device)
    part = point_to_node_partition(points, out["pcd_nodes"], points_per_patch)
    return {
        "img_node_mask": img_mask,
        "pcd_patch_idx": part["patch_idx"],
        "pcd_patch_mask": part["patch_mask"],
        "pcd_node_size": part["node_size"],
        "pcd_node_mask": part["node_size"] > min_node_size,
    }


def gt_nodes(out: dict, batch: dict, radius_3d: float, radius_2d: float) -> dict:
    """Ground-truth image-node / point-node pairs (``patches.gt_node_correspondences``).

    Reads ``out``: "image" (1, C, H, W), "img_patches", "points_f" (N, 3), "pcd_patch_idx",
    "pcd_patch_mask", "pcd_node_mask"; ``batch``: "depth_m", "K" (3, 3), "T_cam_cloud" (4, 4).

    Returns:
        gt_node_img (G,) int64, gt_node_pcd (G,) int64: the pairs (both overlaps > 0);
        gt_node_overlap_min (G,), gt_node_overlap_max (G,): the smaller / larger of the two
            overlap ratios.
    """
    H, W = out["image"].shape[-2:]
    gt = gt_node_correspondences(
        out["img_patches"],
        batch["depth_m"].reshape(H, W),
        batch["K"],
        out["points_f"],
        out["pcd_patch_idx"],
        out["pcd_patch_mask"],
        out["pcd_node_mask"],
        batch["T_cam_cloud"],
        radius_3d=radius_3d,
        radius_2d=radius_2d,
    )
    return {
        "gt_node_img": gt["img_idx"],
        "gt_node_pcd": gt["pcd_idx"],
        "gt_node_overlap_min": gt["overlap_min"],
        "gt_node_overlap_max": gt["overlap_max"],
    }


def apply_oca(oca: nn.Module, out: dict, use_masks: bool) -> dict:
    """The OCA slot: refine the coarse features with ``oca``.

    Reads ``out``: "img_feats_c" (N_img, d), "pcd_feats_c" (Nc, d) and, with ``use_masks``,
    "img_node_mask" (N_img,) / "pcd_node_mask" (Nc,) (invalid nodes are left out of OCA). A
    layer with ``refine`` (``oca_bench.oca.layer.OCA``) is called through it, any other module as
    ``oca(x, y, [x_mask, y_mask]) -> (x, y)``.

    Returns:
        img_feats_c (N_img, d), pcd_feats_c (Nc, d): the refined features;
        oca_trace (only when the layer traces): list over the steps k = 0..T of dicts
            ("entropy", "top1", "y_sparsity", "y_block", "rho_block"; ``oca.attention_stats``).
    """
    masks = {"x_mask": out["img_node_mask"], "y_mask": out["pcd_node_mask"]} if use_masks else {}
    x, y = out["img_feats_c"], out["pcd_feats_c"]
    if not callable(getattr(oca, "refine", None)):
        x, y = oca(x, y, **masks)
        return {"img_feats_c": x, "pcd_feats_c": y}
    res = oca.refine(x, y, **masks)
    new = {"img_feats_c": res["x"], "pcd_feats_c": res["y"]}
    if res.get("trace") is not None:
        new["oca_trace"] = res["trace"]
    return new
