# @package _global_
# recipe=matr: how 2D3D-MATR learns and matches (docs/reference.md, part "2D3D-MATR"), the default of scale=paper.
# A recipe sets how a model learns and matches (optimiser, losses, matching thresholds, PnP
# method, which baselines start from Matr); the scale sets the sizes. Values land in the scale's
# own keys (scale.train.*, scale.model.*, scale.eval.*); `recipe` names the recipe (MLflow tag
# oca_bench.recipe). Every recipe sets every key below (tests/test_config.py checks it);
# scale.model.loss.fine_patches only where the fine loss is not MATR's.
recipe: matr
scale:
  train:
    lr: 1.0e-4                # Adam (docs/reference.md M5)
    lr_decay: 0.95            # step decay per epoch; later stages of a chain resume it
    weight_decay: 1.0e-6      # Adam's L2 weight decay
    start_from_matr: []       # one-stage baselines that start from Matr's pretraining stage and
                              # train as a second stage (none: all from scratch, as published)
  model:
    grayscale: false          # OCA protocol: RGB input (true = MATR's published grey input)
    loss:                     # losses.MatrLoss: coarse_weight * coarse + fine_weight * fine
      coarse_weight: 1.0
      fine_weight: 1.0
      coarse:                 # losses.CoarseCircleLoss over node pairs (docs/reference.md M3.2)
        kind: circle          # circle (MATR) | infonce
        positive_overlap: 0.3     # node pairs overlapping more are positives
        negative_overlap: 0.2     # ... less are negatives
        log_scale: 40.0
        pos_margin: 0.1
        neg_margin: 1.4
        temperature: 0.1          # infonce only
        matr_overlap_bug: false   # true: MATR's code fills the max overlaps with the min ones
      fine:                   # losses.FineCircleLoss over GT pixel-point pairs (docs/reference.md M3.3)
        kind: circle
        max_correspondences: 256  # GT pixel-point pairs drawn per image
        log_scale: 24.0
        pos_margin: 0.1
        neg_margin: 1.4
        temperature: 0.1          # infonce only
  eval:                       # matching (docs/reference.md M2.8-M2.10, the 7-Scenes config)
    coarse_topk: 3            # mutual top-k node pairs (RGB-D V2 config: 5)
    coarse_threshold: 0.75    # kept: feature distance <= this (RGB-D V2 config: 0.85)
    num_correspondences: 96   # fewer kept: the 96 nearest mutual pairs instead
    fine_topk: 1              # mutual top-k per patch pair (RGB-D V2 config: 2)
    fine_threshold: 0.75      # fine similarity (cos + 1) / 2 kept above
    pnp_method: ransac        # geometry.pnp_ransac: ransac (MATR: P3P RANSAC), usac, magsac, ...
    pnp_refine: false         # Levenberg-Marquardt on the inliers after the robust fit
