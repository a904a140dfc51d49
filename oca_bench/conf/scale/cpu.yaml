# scale=cpu (the default): sizes for a 2-core laptop CPU, as the OCA demo (12x16 coarse grid).
# A scale sets sizes only (images, points, channels, grids, epochs, pair caps, pixel and metre
# radii); how it learns and matches is the recipe (conf/recipe/), default here: cpu_fast.
# Sections: data.* (the data layer), model.* (the skeleton), train.* (stages), eval.* (tests).
defaults:
  # the primary config's recipe entry (a plain /recipe here would be scale.recipe);
  # recipe=NAME on the command line wins
  - override /recipe@_global_.recipe: cpu_fast
  - _self_

name: cpu
data:                       # oca_bench.data (the data layer)
  image_hw: [120, 160]
  max_points: 4096
  num_stages: 4               # point pyramid of the collate
  base_voxel_m: 0.025         # as 2D3D-MATR; stage voxels .05/.1/.2 m
  radius_factor: 2.5          # radii .0625/.125/.25/.5 m
  neighbor_limits: null       # per stage; null: calibrated on the training data (MATR's rule)
  synthetic_scenes: 2         # synthetic data: 2 rooms x 3 sequences x 150 frames (2 train, 1 test
  synthetic_sequences: 3      # sequence per room, as 7-Scenes' rooms)
  synthetic_frames: 150
  fragment_frames: 5          # pairs (oca_bench.data.pairs)
  fragment_voxel_m: 0.02
  image_stride: 3
  max_image_offset: 8
  overlap_threshold: 0.5      # as 2D3D-MATR's 7-Scenes filter
  max_pairs_per_fragment: 4
  corr_radius_3d_m: 0.0375    # GT pixel-point pairs (docs/reference.md M1.3)
  corr_radius_2d_px: 4.0      # 8 px at 640 wide, scaled (x2 for the coarser pixel grid)
train:
  seeds: [0, 1, 2]            # zero_shot's experiment.seeds: make run's table rests on 3
  epochs_pretrain: 2          # E1 (paper: 25)
  epochs_continue: 1          # E2 (paper: 7)
  epochs_finetune: 1
  max_train_pairs: 300        # evenly spaced subset of the training pairs (null: all)
  max_continue_pairs: 50      # the continue stages (E2)
  max_second_stage_pairs: 150   # stage 2 of a two-stage baseline (after Matr's pretraining)
eval:                       # test time only: these enter evaluation keys, never stage keys
  max_test_pairs: 240         # evenly spaced subset of the test pairs (null: all)
  pnp_iterations: 5000
  pnp_reprojection_px: 4.0    # MATR's 8 px at 640 wide is 2 px at 160; x2 because the fine
                              # matches sit on a 2-px grid (patch_stride) that does not shrink
model:                      # oca_bench.models.lit.I2PLitModule(**model, ...) / models.skeleton.I2PSkeleton
  image_channels: [16, 32, 64]
  fine_dim: 32
  point_init_dim: 16          # point channels 16..256
  base_voxel_m: ${..data.base_voxel_m}   # must equal the data pyramid's
  radius_factor: ${..data.radius_factor}
  transformer_dim: 64
  transformer_heads: 4
  transformer_blocks: [self, cross, self, cross, self, cross]
  coarse_grid: [12, 16]       # as the OCA demo; 10x10 px blocks on 120x160
  num_levels: 3               # 192 + 48 + 12 = 252 image nodes
  patch_stride: 2
  points_per_patch: 64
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
      negative_radius_2d: 6.0   # 1.5 x the positive radius, as MATR's 12 / 8 px
