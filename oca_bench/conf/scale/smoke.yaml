# scale=smoke: tiny images and clouds for tests; a whole experiment table in about a minute.
name: smoke
data:                       # oca_bench.data (the data layer); sizes measured in its report
  image_hw: [48, 64]
  max_points: 1024
  num_stages: 4               # point pyramid of the collate
  base_voxel_m: 0.06          # stage voxels .12/.24/.48 m: ~30-80 stage-3 nodes (median ~70)
  radius_factor: 2.5
  synthetic_scenes: 2         # synthetic data: 2 rooms x 2 sequences x 40 frames
  synthetic_sequences: 2
  synthetic_frames: 40
  fragment_frames: 3          # pairs (oca_bench.data.pairs)
  fragment_voxel_m: 0.04
  image_stride: 1
  max_image_offset: 6
  overlap_threshold: 0.3
  max_pairs_per_fragment: 4
  corr_radius_3d_m: 0.075     # GT pixel-point pairs (matr.md 1.3), coarser for 1024 points
  corr_radius_2d_px: 2.0
train:
  epochs_pretrain: 1
  epochs_continue: 1
  epochs_finetune: 1
  max_train_pairs: 4
eval:                       # test time only: these enter evaluation keys, never stage keys
  max_test_pairs: 3
  coarse_topk: 3
  coarse_threshold: 0.75
  num_correspondences: 96
  fine_topk: 1
  fine_threshold: 0.75
  pnp_iterations: 1000
  pnp_reprojection_px: 1.0  # 8 px at 640 wide, scaled to 64 (0.8 px), rounded up
  pnp_method: usac          # ransac (as 2D3D-MATR), usac, usac_lo, magsac, prosac
  pnp_refine: true          # Levenberg-Marquardt on the inliers after the robust fit
model:                      # oca_bench.lit.I2PLitModule(**model, ...) / models.skeleton.I2PSkeleton
  grayscale: false          # OCA protocol: RGB input (true = the original MATR's grey input)
  image_channels: [8, 16, 32]
  fine_dim: 16
  point_init_dim: 8         # point channels 8..128
  base_voxel_m: ${oc.select:..data.base_voxel_m,0.05}   # must equal the data pyramid's
  radius_factor: ${oc.select:..data.radius_factor,2.5}
  transformer_dim: 32
  transformer_heads: 4
  transformer_blocks: [self, cross, self, cross, self, cross]
  coarse_grid: [6, 8]       # 8x8 px blocks on 48x64
  num_levels: 2             # 6x8 + 3x4 = 60 image nodes
  patch_stride: 2
  points_per_patch: 32
  min_node_size: 5
  gt_radius_3d: ${oc.select:..data.corr_radius_3d_m,0.075}   # = the data GT pairs'
  gt_radius_2d: ${oc.select:..data.corr_radius_2d_px,2.0}
  loss:
    coarse: {matr_overlap_bug: false}
    fine:
      max_correspondences: 256
      positive_radius_3d: ${oc.select:....data.corr_radius_3d_m,0.075}
      negative_radius_3d: 0.15
      positive_radius_2d: ${oc.select:....data.corr_radius_2d_px,2.0}
      negative_radius_2d: 3.0
