"""A model that learns nothing fails the default test run.

Smoke-scale experiments train for a handful of steps and report IR ~ 0 whatever the model does,
so this is the check that learning works: I2PLitModule at the smoke model size overfits three
synthetic pairs (generated, paired and collated by the data layer) with the fine patch loss that
scale=cpu trains with, and the inlier ratio of its predicted correspondences on those pairs
(IR, the registration metric) rises from 0 to far above it; the coarse matches (PIR) too.

Measured (150 steps, lr 1e-3, one thread, seeds 0-5): IR 0.000 at initialisation for every
seed, 0.37-0.45 after; PIR 0.00-0.22 -> 0.95-0.99; ~10 s of training. The bounds below
(IR >= 0.2, PIR >= 0.6) leave a wide margin below those and far above the start. Learning
broken is caught: with lr = 0 (below) or a zero gradient (loss * 0) the weights stay at their
initialisation and IR stays 0; a detached loss makes Lightning raise.
"""

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader
from toy_batch import scale_config

from oca_bench.data.build import build_source_datasets
from oca_bench.data.collate import PyramidCollate, calibrate_neighbors
from oca_bench.models.lit import I2PLitModule
from oca_bench.run.experiment import EVAL_MODEL_KEYS

STEPS = 150
MIN_IR, MIN_PIR = 0.2, 0.6
# test-time matching and PnP: the smoke scale's (scale.eval)
EVAL = scale_config("smoke")["eval"]
MATCHING = {k: EVAL[k] for k in EVAL_MODEL_KEYS}
PNP = {k: EVAL[k] for k in ("pnp_iterations", "pnp_reprojection_px")}
# the optimiser's other settings and MATR's PnP (IR does not depend on the PnP)
FIXED = {"weight_decay": 1e-6, "lr_decay": 0.95, "pnp_method": "ransac", "pnp_refine": False}


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """Three collated training pairs of a generated 7-Scenes-like room (no augmentation)."""
    tmp = tmp_path_factory.mktemp("learning")
    data = {k: v for k, v in scale_config("smoke")["data"].items()}
    source = {
        "format": "seven_scenes",
        "root": str(tmp / "raw"),
        "synthetic": True,
        "domain": "seven_scenes_like",
        "scenes": 1,
        "frames": 10,
        "sequences_per_scene": 2,
        "seed": 0,
        "pairs": {"augment_train": False},
        "split_protocol": "official",
        "on_bad_frame": "skip",
    }
    train = build_source_datasets(source, data, cache_dir=tmp / "cache", gt_correspondences=False)[
        "train"
    ]
    assert len(train) >= 3
    kw = {k: data[k] for k in ("num_stages", "base_voxel_m", "radius_factor")}
    collate = PyramidCollate(neighbor_limits=calibrate_neighbors(train, kw), **kw)
    picks = np.linspace(0, len(train) - 1, 3).round().astype(int)
    return [collate([train[int(i)]]) for i in picks]


def make_module(lr: float, seed: int = 0) -> I2PLitModule:
    model = {**scale_config("smoke")["model"], **MATCHING}
    model["loss"] = {**model["loss"], "fine_patches": {"max_patches": 32}}
    return I2PLitModule(model=model, lr=lr, rng_seed=seed, num_examples=0, **PNP, **FIXED)


def scores(module: I2PLitModule, pairs) -> tuple[float, float]:
    """Mean IR and PIR of ``module``'s predictions on ``pairs``."""
    module.eval()
    with torch.no_grad():
        recs = [module._evaluate(b, with_loss=False)[0] for b in pairs]
    module.train()
    return float(np.mean([r["IR"] for r in recs])), float(np.nanmean([r["PIR"] for r in recs]))


def overfit(pairs, lr: float, steps: int) -> tuple[tuple[float, float], tuple[float, float]]:
    module = make_module(lr)
    before = scores(module, pairs)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        limit_val_batches=0,
    )
    repeats = steps // len(pairs) + 1
    trainer.fit(module, DataLoader(pairs * repeats, batch_size=1, collate_fn=lambda x: x[0]))
    return before, scores(module, pairs)


def learned(before, after) -> bool:
    (ir0, pir0), (ir1, pir1) = before, after
    return ir1 >= MIN_IR and ir1 >= ir0 + 0.15 and pir1 >= MIN_PIR and pir1 > pir0


def test_overfitting_three_pairs_lifts_the_inlier_ratio(pairs):
    before, after = overfit(pairs, lr=1e-3, steps=STEPS)
    assert before[0] < 0.05, f"IR at initialisation {before[0]:.3f}: the check measures nothing"
    assert learned(before, after), f"no learning: (IR, PIR) {before} -> {after} in {STEPS} steps"


def test_the_check_fails_when_nothing_learns(pairs):
    """lr = 0: the weights never move (a few steps suffice to show the check then fails)."""
    before, after = overfit(pairs, lr=0.0, steps=6)
    assert after == before
    assert not learned(before, after)
