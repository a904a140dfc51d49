"""Test-time evaluation and record keeping of :class:`oca_bench.models.lit.I2PLitModule`.

The LightningModule runs the model (seeded, timed) and hands its output dict here:

- ``register_pair(out, batch, pnp, time_model_s) -> (record, context)``: PnP-RANSAC on the
  predicted correspondences and the pair's metrics (``metrics.pair_metrics``);
- ``overlay_example(batch, record, context) -> example``: what a test overlay plot needs;
- ``raise_if_non_finite`` (the NaN guard) and ``epoch_keyed_datasets`` (the training datasets
  whose augmentation is re-keyed by epoch).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from oca_bench import geometry, metrics


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or inf; the message names the step and the loss term."""


def raise_if_non_finite(terms: dict, stage: str, step: int, epoch: int, pair_id) -> None:
    """``NonFiniteLossError`` naming the stage ("train" | "val"), step, epoch, pair and the first
    non-finite term of ``terms`` (name -> scalar tensor)."""
    for name, value in terms.items():
        if not bool(torch.isfinite(value.detach()).all()):
            raise NonFiniteLossError(
                f"{stage}: non-finite loss at step {step} (epoch {epoch}, pair {pair_id}): "
                f"loss term {name!r} = {float(value.detach())}"
            )


def register_pair(out: dict, batch: dict, pnp: dict, time_model_s: float) -> tuple[dict, dict]:
    """PnP-RANSAC + per-pair metrics of one evaluated pair.

    Args:
        out: the skeleton's output with matching and GT: "corr_points" (C, 3), "corr_uv"
            (C, 2), "corr_scores" (C,), "coarse_img_idx" / "coarse_pcd_idx" (Mc,),
            "gt_node_img" / "gt_node_pcd" (G,).
        batch: "points" (N, 3), "K" (3, 3), "T_cam_cloud" (4, 4), "depth_m" (H, W) or
            (1, 1, H, W), optional "scene", "pair_id".
        pnp: ``geometry.pnp_ransac`` settings "iterations", "reprojection_px", "confidence",
            "method", "refine" (the correspondence scores go in for method "prosac").
        time_model_s: the model's forward time, recorded as is.

    Returns:
        record: ``metrics.pair_metrics`` (IR, FMR, RR, RRE, RTE, PIR, n_corr, rmse,
            registered, ...) plus "scene", "pair_id", "n_coarse", "time_model_s",
            "time_pnp_s", "T_est" (4 x 4 list or None);
        context: "out", "T_est" (4, 4) or None, "T_gt" (4, 4), "uv" (C, 2), "pts" (C, 3),
            "K" (3, 3) as numpy (float64 for the poses and K).
    """
    pts = out["corr_points"].detach().cpu().numpy()
    uv = out["corr_uv"].detach().cpu().numpy()
    K = batch["K"].detach().cpu().double().numpy()
    scores = out["corr_scores"].detach().cpu().numpy() if pnp["method"] == "prosac" else None
    t0 = time.perf_counter()
    T_est = geometry.pnp_ransac(
        pts,
        uv,
        K,
        iterations=pnp["iterations"],
        reprojection_px=pnp["reprojection_px"],
        confidence=pnp["confidence"],
        method=pnp["method"],
        refine=bool(pnp["refine"]),
        scores=scores,
    )
    t1 = time.perf_counter()
    T_gt = batch["T_cam_cloud"].detach().cpu().double().numpy()
    rec = metrics.pair_metrics(
        batch["points"].detach().cpu().numpy(),
        pts,
        uv,
        batch["depth_m"].detach().cpu().numpy(),
        K,
        T_gt,
        T_est,
        pred_node_img=out["coarse_img_idx"].cpu().numpy(),
        pred_node_pcd=out["coarse_pcd_idx"].cpu().numpy(),
        gt_node_img=out["gt_node_img"].cpu().numpy(),
        gt_node_pcd=out["gt_node_pcd"].cpu().numpy(),
    )
    rec.update(
        scene=str(batch.get("scene", "default")),
        pair_id=str(batch.get("pair_id", "")),
        n_coarse=int(len(out["coarse_img_idx"])),
        time_model_s=time_model_s,
        time_pnp_s=t1 - t0,
        T_est=None if T_est is None else T_est.tolist(),
    )
    ctx = {"out": out, "T_est": T_est, "T_gt": T_gt, "uv": uv, "pts": pts, "K": K}
    return rec, ctx


def overlay_example(batch: dict, rec: dict, ctx: dict) -> dict:
    """One test overlay: "scene", "pair_id", "image" (H, W, 3) uint8, "corr_uv" (C, 2),
    "inliers" (C,) bool (``metrics.inlier_mask`` under the GT pose), "T_gt" (4, 4), "T_est"
    (4, 4) or None, "IR", "RR", and "oca_trace" when the model's output has one."""
    img = batch["image"][0].detach().cpu().float().numpy().transpose(1, 2, 0)
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    example = {
        "scene": rec["scene"],
        "pair_id": rec["pair_id"],
        "image": (np.clip(img, 0.0, 1.0) * 255).round().astype(np.uint8),
        "corr_uv": ctx["uv"],
        "inliers": metrics.inlier_mask(
            ctx["pts"], ctx["uv"], batch["depth_m"].cpu().numpy(), ctx["K"], ctx["T_gt"]
        ),
        "T_gt": ctx["T_gt"],
        "T_est": ctx["T_est"],
        "IR": rec["IR"],
        "RR": rec["RR"],
    }
    if "oca_trace" in ctx["out"]:
        example["oca_trace"] = ctx["out"]["oca_trace"]
    return example


def epoch_keyed_datasets(trainer) -> list:
    """The trainer's training datasets that re-key their augmentation by epoch (``set_epoch``),
    through ``Subset`` / ``ConcatDataset`` wrappers."""
    loaders = getattr(trainer, "train_dataloader", None) if trainer is not None else None
    if loaders is None:
        return []
    if isinstance(loaders, dict):
        loaders = list(loaders.values())
    elif not isinstance(loaders, list | tuple):
        loaders = [loaders]
    found, todo = [], [getattr(dl, "dataset", None) for dl in loaders]
    while todo:
        ds = todo.pop()
        if ds is None:
            continue
        if callable(getattr(ds, "set_epoch", None)):
            found.append(ds)
        todo.extend(getattr(ds, "datasets", None) or [getattr(ds, "dataset", None)])
    return found
