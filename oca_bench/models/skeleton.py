"""The shared I2P skeleton: 2D3D-MATR in plain PyTorch with baseline hooks and the OCA slot.

Pipeline (docs/reference.md M2; hook names from ``baselines/base.py``)::

    image (1, 3, H, W) -> [grey] - mean -> ImageBackbone
        -> fine (1, C_f, H, W), coarse (1, C, H/8, W/8)
    points_list ... -> PointBackbone -> fine (N, C_f), coarse (Nc, C')
        [adapter.fine_features]
    coarse map resized to the Gh x Gw grid -> FusionTransformer -> ImagePyramid
        -> img_feats_c (N_img_nodes, d), pcd_feats_c (Nc, d)   [adapter.coarse_features]
        -> [OCA] -> L2 normalisation -> coarse distance       [adapter.coarse_distance]
    (GT, when the batch has T_cam_cloud) GT node pairs + overlaps
    (match) coarse matching [adapter.coarse_matcher] -> fine matching
        -> pixel-point correspondences

``I2PSkeleton.forward(batch, compute_gt=None, match=None, generator=None) -> out`` with the
batch of ``oca_bench.data.collate.PyramidCollate`` (batch size 1). ``out`` holds every key
listed in ``baselines/base.py`` plus, with ``match``: "coarse_img_idx", "coarse_pcd_idx",
"coarse_scores" (M,), "corr_uv" (C, 2) int64 pixels (u, v), "corr_pixel" (C,),
"corr_point_idx" (C,), "corr_points" (C, 3) cloud frame, "corr_scores" (C,); with an OCA layer
that traces, "oca_trace" (list over its steps k = 0..T of dicts "entropy", "top1", "y_sparsity",
"y_block", "rho_block": ``oca.attention_stats``);
"generator" (the ``torch.Generator`` given, if any: the loss and the adapters draw from it).
``forward`` = ``head(encode(batch, compute_gt, generator), match)``: ``encode`` runs everything up
to the OCA slot, ``head(out, match, oca=...)`` the rest with the skeleton's own OCA layer or
another one, so evaluations that differ only in OCA share one encoding.
``I2PSkeleton.loss(out, batch) -> {"loss", "coarse_loss", "fine_loss", <adapter extras>}``.

The OCA layer (``oca=``, e.g. ``oca_bench.oca.layer.build_oca(settings)``) is given at construction
and fixed; it has no parameters or buffers, so a state dict of the model with OCA loads into
the model without it and back (strict). Evaluating a checkpoint with other OCA settings = a
new skeleton with that layer + ``load_state_dict``. Node masks, point patches, GT node pairs
and the OCA slot: ``skeleton_nodes``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from oca_bench.models.baselines.base import BaselineAdapter, build_adapter
from oca_bench.models.image_backbone import ImageBackbone
from oca_bench.models.image_pyramid import ImagePyramid, level_grids
from oca_bench.models.losses import MatrLoss
from oca_bench.models.matching import coarse_mutual_topk, fine_matching
from oca_bench.models.patches import image_patches
from oca_bench.models.point_backbone import PointBackbone
from oca_bench.models.skeleton_nodes import PairMemo, apply_oca, gt_nodes, node_partition
from oca_bench.models.transformer import FusionTransformer

LUMINANCE = (0.2125, 0.7154, 0.0721)  # skimage rgb2gray, as 2D3D-MATR's loader
REQUIRED_KEYS = ("image", "points", "feats", "points_list", "neighbors_list")


class I2PSkeleton(nn.Module):
    """2D3D-MATR with hook points; ``adapter`` = the baseline, ``oca`` = the optional OCA layer."""

    def __init__(
        self,
        grayscale: bool = False,
        image_channels: tuple[int, int, int] | list[int] = (128, 256, 512),
        fine_dim: int = 128,
        point_input_dim: int = 1,
        point_init_dim: int = 64,
        kernel_size: int = 15,
        base_voxel_m: float = 0.025,
        radius_factor: float = 2.5,
        sigma_factor: float = 2.0,
        transformer_dim: int = 256,
        transformer_heads: int = 4,
        transformer_blocks: tuple[str, ...] | list[str] = ("self", "cross") * 3,
        num_freqs: int = 10,
        coarse_grid: tuple[int, int] | list[int] = (24, 32),
        num_levels: int = 3,
        patch_stride: int = 2,
        points_per_patch: int = 128,
        min_node_size: int = 5,
        gt_radius_3d: float = 0.0375,
        gt_radius_2d: float = 8.0,
        coarse_topk: int = 3,
        coarse_threshold: float = 0.75,
        num_correspondences: int = 96,
        fine_topk: int = 1,
        fine_threshold: float = 0.75,
        oca_use_masks: bool = False,
        loss: dict | None = None,
        adapter: BaselineAdapter | str | None = None,
        adapter_kwargs: dict | None = None,
        oca: nn.Module | None = None,
    ):
        super().__init__()
        self.grayscale = bool(grayscale)
        self.coarse_grid = (int(coarse_grid[0]), int(coarse_grid[1]))
        self.num_levels = int(num_levels)
        level_grids(self.coarse_grid, self.num_levels)  # validates divisibility
        self.patch_stride = int(patch_stride)
        self.points_per_patch = int(points_per_patch)
        self.min_node_size = int(min_node_size)
        self.gt_radius_3d, self.gt_radius_2d = float(gt_radius_3d), float(gt_radius_2d)
        self.coarse_topk, self.coarse_threshold = int(coarse_topk), float(coarse_threshold)
        self.num_correspondences = int(num_correspondences)
        self.fine_topk, self.fine_threshold = int(fine_topk), float(fine_threshold)
        self.oca_use_masks = bool(oca_use_masks)
        self.fine_dim, self.coarse_dim = int(fine_dim), int(transformer_dim)

        self.image_backbone = ImageBackbone(1 if grayscale else 3, image_channels, fine_dim)
        self.point_backbone = PointBackbone(
            input_dim=point_input_dim,
            init_dim=point_init_dim,
            fine_dim=fine_dim,
            init_radius=base_voxel_m * radius_factor,
            init_sigma=base_voxel_m * sigma_factor,
            kernel_size=kernel_size,
        )
        self.transformer = FusionTransformer(
            img_in_dim=self.image_backbone.coarse_dim,
            pcd_in_dim=self.point_backbone.coarse_dim,
            dim=transformer_dim,
            num_heads=transformer_heads,
            blocks=tuple(transformer_blocks),
            num_freqs=num_freqs,
        )
        self.pyramid = ImagePyramid(transformer_dim, num_levels)
        self.loss_fn = MatrLoss(**(loss or {}))
        if adapter is None or isinstance(adapter, str):
            adapter = build_adapter(
                adapter or "matr",
                fine_dim=self.fine_dim,
                coarse_dim=self.coarse_dim,
                coarse_grid=self.coarse_grid,
                num_levels=self.num_levels,
                **(adapter_kwargs or {}),
            )
        elif adapter_kwargs:
            raise ValueError("I2PSkeleton: adapter_kwargs given with an already built adapter")
        if not isinstance(adapter, BaselineAdapter):
            raise TypeError(f"I2PSkeleton: adapter must be a BaselineAdapter, got {adapter!r}")
        self.adapter = adapter
        if oca is not None and not isinstance(oca, nn.Module):
            raise TypeError(f"I2PSkeleton: oca must be an nn.Module or None, got {oca!r}")
        if oca is not None and oca.state_dict():
            raise ValueError(
                "I2PSkeleton: the OCA layer must have no parameters or buffers (the state dict "
                "is the same with and without OCA)"
            )
        self.oca = oca  # a submodule with an empty state dict, fixed for the model's life

    # ------------------------------------------------------------------ forward

    def _hook(self, name: str):
        """The adapter's hook when it is active, else the Matr default."""
        if self.adapter.active:
            return getattr(self.adapter, name)
        return getattr(BaselineAdapter, name).__get__(self.adapter)

    def prepare_image(self, image: torch.Tensor) -> torch.Tensor:
        """(1, 3, H, W) RGB in [0, 1] -> (1, 1|3, H, W) grey or RGB minus its per-image mean."""
        if image.dim() != 4 or image.shape[0] != 1 or image.shape[1] not in (1, 3):
            raise ValueError(
                f"I2PSkeleton: batch['image'] must be (1, 3, H, W), got {tuple(image.shape)}"
            )
        if self.grayscale and image.shape[1] == 3:
            w = image.new_tensor(LUMINANCE).view(1, 3, 1, 1)
            image = (image * w).sum(dim=1, keepdim=True)
        elif not self.grayscale and image.shape[1] == 1:
            raise ValueError("I2PSkeleton: grayscale=False needs an RGB (1, 3, H, W) image")
        return image - image.mean(dim=(2, 3), keepdim=True)

    def forward(
        self,
        batch: dict,
        compute_gt: bool | None = None,
        match: bool | None = None,
        generator: torch.Generator | None = None,
    ) -> dict:
        """``head(encode(batch, compute_gt, generator), match)``: the whole pipeline."""
        if match is None:
            match = not self.training
        return self.head(self.encode(batch, compute_gt, generator), match)

    def encode(
        self,
        batch: dict,
        compute_gt: bool | None = None,
        generator: torch.Generator | None = None,
    ) -> dict:
        """Everything up to the OCA slot: backbones, transformer, image pyramid, node
        partition, GT node pairs (``compute_gt``; None: when the batch has a pose and depth)
        and the adapter's ``coarse_features``. Independent of the OCA layer, so one encoding
        serves evaluations that differ only in it (:meth:`head` with ``oca=``)."""
        missing = [k for k in REQUIRED_KEYS if k not in batch]
        if missing:
            raise KeyError(f"I2PSkeleton.forward: batch lacks {missing} (see the batch contract)")
        if compute_gt is None:
            compute_gt = "T_cam_cloud" in batch and "depth_m" in batch
        image = self.prepare_image(batch["image"])
        H, W = image.shape[-2:]
        gh, gw = self.coarse_grid
        if H % gh or W % gw:
            raise ValueError(f"image {H}x{W} not divisible by the coarse grid {gh}x{gw}")
        points = batch["points"]
        out: dict = {"image": image, "points_f": points}
        if generator is not None:  # the random draws of losses and adapters come from it
            out["generator"] = generator

        img = self.image_backbone(image)
        pcd = self.point_backbone(
            batch["feats"],
            batch["points_list"],
            batch["neighbors_list"],
            batch["subsampling_list"],
            batch["upsampling_list"],
        )
        out.update(
            img_feats_f=img["fine"],
            pcd_feats_f=pcd["fine"],
            img_feats_backbone_c=img["coarse"],
            pcd_feats_backbone_c=pcd["coarse"],
        )
        out = self._hook("fine_features")(out)

        pcd_nodes = batch["points_list"][-1]
        out["pcd_nodes"] = pcd_nodes
        tok = F.interpolate(img["coarse"], size=(gh, gw), mode="bilinear", align_corners=True)
        fused = self.transformer(tok.flatten(2)[0].t(), pcd["coarse"], (gh, gw), pcd_nodes)
        out.update(fused)
        out.update(self.pyramid(fused["img_tokens"], (gh, gw)))
        out["pcd_feats_c"] = fused["pcd_tokens"]

        out.update(self.pair_nodes(out, batch, compute_gt))
        return self._hook("coarse_features")(out)

    def pair_nodes(self, out: dict, batch: dict, compute_gt: bool) -> dict:
        """The image patches, node partition and (``compute_gt``) GT node pairs of ``out``'s
        pair: functions of the pair and of this skeleton's sizes and radii, not of the
        weights. Kept in the batch's ``memo`` (:class:`~oca_bench.models.skeleton_nodes.
        PairMemo`, where it has one) under those settings and reused from there."""
        memo = batch.get("memo")
        if not isinstance(memo, PairMemo):
            return self._pair_nodes(out, batch, compute_gt)
        key = (
            tuple(out["image"].shape[-2:]),
            self.coarse_grid,
            self.num_levels,
            self.patch_stride,
            self.points_per_patch,
            self.min_node_size,
            (self.gt_radius_3d, self.gt_radius_2d) if compute_gt else None,
            batch.get("depth_m") is not None,
            str(out["points_f"].device),
        )
        kept = memo.get(key)
        if kept is None:
            # plain tensors even in a test loop's inference mode: a later pass may run
            # without it (trainer.inference_mode=false)
            with torch.inference_mode(False):
                kept = self._pair_nodes(out, batch, compute_gt)
            memo.put(key, kept)
        return kept

    def _pair_nodes(self, out: dict, batch: dict, compute_gt: bool) -> dict:
        points, depth = out["points_f"], batch.get("depth_m")
        H, W = out["image"].shape[-2:]
        got = {
            "img_patches": image_patches(
                (H, W), self.coarse_grid, self.num_levels, self.patch_stride, points.device
            )
        }
        got.update(node_partition({**out, **got}, depth, self.points_per_patch, self.min_node_size))
        if compute_gt:
            got.update(gt_nodes({**out, **got}, batch, self.gt_radius_3d, self.gt_radius_2d))
        return got

    def head(self, out: dict, match: bool, oca: nn.Module | None | str = "own") -> dict:
        """From the OCA slot on: OCA (the skeleton's own layer, or ``oca``: another
        parameter-free layer, or None for none), L2 normalisation, the coarse distance
        [adapter.coarse_distance] and, with ``match``, matching. ``out`` is :meth:`encode`'s
        dict; it is updated and returned (pass a copy to run several heads on one encoding)."""
        oca = self.oca if isinstance(oca, str) and oca == "own" else oca
        if oca is not None:
            out.update(apply_oca(oca, out, self.oca_use_masks))
        out["img_feats_c_norm"] = F.normalize(out["img_feats_c"], dim=1)
        out["pcd_feats_c_norm"] = F.normalize(out["pcd_feats_c"], dim=1)
        out["coarse_dist"] = self._hook("coarse_distance")(
            out["img_feats_c_norm"], out["pcd_feats_c_norm"], out
        )
        if match:
            out.update(self.match(out))
        return out

    @torch.no_grad()
    def match(self, out: dict) -> dict:
        """Coarse matching (adapter or default) then fine matching; see the module docstring."""
        res = self._hook("coarse_matcher")(
            out["coarse_dist"], out["img_node_mask"], out["pcd_node_mask"], out
        )
        if res is None:
            res = coarse_mutual_topk(
                out["coarse_dist"],
                out["img_node_mask"],
                out["pcd_node_mask"],
                k=self.coarse_topk,
                threshold=self.coarse_threshold,
                num_correspondences=self.num_correspondences,
            )
        img_idx, pcd_idx, scores = res
        fine = fine_matching(
            out["img_feats_f"],
            out["pcd_feats_f"],
            out["img_patches"],
            out["img_level_offsets"],
            out["pcd_patch_idx"],
            out["pcd_patch_mask"],
            img_idx,
            pcd_idx,
            k=self.fine_topk,
            threshold=self.fine_threshold,
        )
        fine["corr_points"] = out["points_f"][fine["corr_point_idx"]]
        fine.update(coarse_img_idx=img_idx, coarse_pcd_idx=pcd_idx, coarse_scores=scores)
        return fine

    def loss(self, out: dict, batch: dict) -> dict[str, torch.Tensor]:
        """Coarse + fine circle losses plus the adapter's extra losses; "loss" is the total."""
        terms = self.loss_fn(out, batch)
        extra = self._hook("extra_losses")(out, batch)
        for name, value in extra.items():
            if name in terms:
                raise KeyError(f"adapter {self.adapter.name!r} extra loss {name!r} clashes")
            terms[name] = value
            terms["loss"] = terms["loss"] + value
        return terms
