# scale=smoke: tiny images and clouds for tests; a whole experiment table in about a minute.
# A scale sets sizes only; how it learns and matches is the recipe (conf/recipe/), default
# here: matr_usac (MATR's recipe, PnP by USAC + LM as at scale=cpu).
defaults:
  # the primary config's recipe entry (a plain /recipe here would be scale.recipe);
  # recipe=NAME on the command line wins
  - override /recipe@_global_.recipe: matr_usac
  - _self_

name: smoke
data:                       # oca_bench.data (the data layer)
  image_hw: [48, 64]
  max_points: 1024
  num_stages: 4               # point pyramid of the collate
  base_voxel_m: 0.06          # stage voxels .12/.24/.48 m
  radius_factor: 2.5
  neighbor_limits: null       # per stage; null: calibrated on the training data (MATR's rule)
  synthetic_scenes: 2         # synthetic data: 2 rooms x 2 sequences x 40 frames
  synthetic_sequences: 2
  synthetic_frames: 40
  fragment_frames: 3          # pairs (oca_bench.data.pairs)
  fragment_voxel_m: 0.04
  image_stride: 1
  max_image_offset: 6
  overlap_threshold: 0.3
  max_pairs_per_fragment: 4
  corr_radius_3d_m: 0.075     # GT pixel-point pairs (docs/reference.md M1.3), coarser for 1024 points
  corr_radius_2d_px: 2.0
train:
  seeds: null                 # zero_shot's experiment.seeds (null: one chain, the run's seed)
  epochs_pretrain: 1
  epochs_continue: 1
  epochs_finetune: 1
  max_train_pairs: 4
  max_continue_pairs: ${.max_train_pairs}       # the continue stages: as pretraining
  max_second_stage_pairs: ${.max_train_pairs}   # stage 2 of a two-stage baseline: as pretraining
eval:                       # test time only: these enter evaluation keys, never stage keys
  max_test_pairs: 3
  pnp_iterations: 1000
  pnp_reprojection_px: 1.0    # 8 px at 640 wide, scaled to 64 (0.8 px), rounded up
model:                      # oca_bench.models.lit.I2PLitModule(**model, ...) / models.skeleton.I2PSkeleton
  image_channels: [8, 16, 32]
  fine_dim: 16
  point_init_dim: 8           # point channels 8..128
  base_voxel_m: ${..data.base_voxel_m}   # must equal the data pyramid's
  radius_factor: ${..data.radius_factor}
  transformer_dim: 32
  transformer_heads: 4
  transformer_blocks: [self, cross, self, cross, self, cross]
  coarse_grid: [6, 8]         # 8x8 px blocks on 48x64
  num_levels: 2               # 6x8 + 3x4 = 60 image nodes
  patch_stride: 2
  points_per_patch: 32
  min_node_size: 5
  point_input_dim: 1          # point input features: a constant 1 per point (MATR)
  kernel_size: 15             # KPConv kernel points (MATR)
  sigma_factor: 2.0           # KPConv kernel extent = base_voxel_m x this (MATR)
  num_freqs: 10               # sinusoidal frequencies of the transformer's position encoding
  oca_use_masks: false        # true: OCA sees only valid nodes (paper form: all nodes)
  gt_radius_3d: ${..data.corr_radius_3d_m}   # = the data GT pairs'
  gt_radius_2d: ${..data.corr_radius_2d_px}
  loss:
    fine:                     # the fine loss's radii; positive = the GT pairs' radii
      positive_radius_3d: ${....data.corr_radius_3d_m}
      negative_radius_3d: 0.15  # 2x the positive radius (MATR: 0.1 m vs 0.0375 m)
      positive_radius_2d: ${....data.corr_radius_2d_px}
      negative_radius_2d: 3.0   # 1.5 x the positive radius, as MATR's 12 / 8 px
