# scale=paper: 2D3D-MATR's published sizes (docs/reference.md, part "2D3D-MATR") and OCA's 25 + 7 epochs.
# A scale sets sizes only; how it learns and matches is the recipe (conf/recipe/), default
# here: matr (MATR's published recipe).
defaults:
  # the primary config's recipe entry (a plain /recipe here would be scale.recipe);
  # recipe=NAME on the command line wins
  - override /recipe@_global_.recipe: matr
  - _self_

name: paper
data:                       # oca_bench.data (the data layer); 2D3D-MATR's settings
  image_hw: [480, 640]
  max_points: 30000
  num_stages: 4               # point pyramid of the collate (docs/reference.md M2.3)
  base_voxel_m: 0.025         # stage voxels .05/.10/.20 m
  radius_factor: 2.5          # radii .0625/.125/.25/.5 m
  neighbor_limits: null       # per stage; null: calibrated on the training data (MATR's rule)
  synthetic_scenes: 7         # synthetic data: 7 rooms x 3 sequences x 500 frames
  synthetic_sequences: 3
  synthetic_frames: 500
  fragment_frames: 25         # pairs (oca_bench.data.pairs): "-2d3d-25"
  fragment_voxel_m: 0.01
  image_stride: 5
  max_image_offset: 25
  overlap_threshold: 0.5      # 2D3D-MATR's 7-Scenes filter (our overlap definition)
  max_pairs_per_fragment: 4
  corr_radius_3d_m: 0.0375    # GT pixel-point pairs (docs/reference.md M1.3)
  corr_radius_2d_px: 8.0
train:
  seeds: null                 # zero_shot's experiment.seeds (null: one chain, the run's seed)
  epochs_pretrain: 25         # E1
  epochs_continue: 7          # E2
  epochs_finetune: 7
  max_train_pairs: null       # null: all training pairs
  max_continue_pairs: ${.max_train_pairs}       # the continue stages (E2): all, as pretraining
  max_second_stage_pairs: ${.max_train_pairs}   # stage 2 of a two-stage baseline: all
eval:                       # test time only: these enter evaluation keys, never stage keys
  max_test_pairs: null        # null: all test pairs
  pnp_iterations: 50000       # as MATR
  pnp_reprojection_px: 8.0    # as MATR, at 640 wide
model:                      # oca_bench.models.lit.I2PLitModule(**model, ...) / models.skeleton.I2PSkeleton
  image_channels: [128, 256, 512]
  fine_dim: 128
  point_init_dim: 64          # point channels 64..1024
  base_voxel_m: ${..data.base_voxel_m}   # must equal the data pyramid's
  radius_factor: ${..data.radius_factor}
  transformer_dim: 256
  transformer_heads: 4
  transformer_blocks: [self, cross, self, cross, self, cross]
  coarse_grid: [24, 32]
  num_levels: 3               # 768 + 192 + 48 = 1008 image nodes
  patch_stride: 2
  points_per_patch: 128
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
      negative_radius_3d: 0.1   # as MATR
      positive_radius_2d: ${....data.corr_radius_2d_px}
      negative_radius_2d: 12.0  # as MATR (1.5 x the positive radius)
