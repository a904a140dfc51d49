# scale=paper: 2D3D-MATR's published settings (reference/matr.md) and OCA's 25 + 7 epochs.
name: paper
data:                       # oca_bench.data (the data layer); 2D3D-MATR's settings
  image_hw: [480, 640]
  max_points: 30000
  num_stages: 4               # point pyramid of the collate (matr.md 2.3)
  base_voxel_m: 0.025         # stage voxels .05/.10/.20 m
  radius_factor: 2.5          # radii .0625/.125/.25/.5 m
  synthetic_scenes: 7         # synthetic data: 7 rooms x 3 sequences x 500 frames
  synthetic_sequences: 3
  synthetic_frames: 500
  fragment_frames: 25         # pairs (oca_bench.data.pairs): "-2d3d-25"
  fragment_voxel_m: 0.01
  image_stride: 5
  max_image_offset: 25
  overlap_threshold: 0.5      # 2D3D-MATR's 7-Scenes filter (our overlap definition)
  max_pairs_per_fragment: 4
  corr_radius_3d_m: 0.0375    # GT pixel-point pairs (matr.md 1.3)
  corr_radius_2d_px: 8.0
train:
  epochs_pretrain: 25
  epochs_continue: 7
  epochs_finetune: 7
  max_train_pairs: null
eval:                       # test time only: these enter evaluation keys, never stage keys
  max_test_pairs: null
  coarse_topk: 3            # 7-Scenes config (RGB-D V2 config: 5)
  coarse_threshold: 0.75    # 7-Scenes config (RGB-D V2 config: 0.85)
  num_correspondences: 96
  fine_topk: 1              # 7-Scenes config (RGB-D V2 config: 2)
  fine_threshold: 0.75
  pnp_iterations: 50000
  pnp_reprojection_px: 8.0
  pnp_method: ransac          # ransac (as 2D3D-MATR), usac, usac_lo, magsac, prosac
  pnp_refine: false          # Levenberg-Marquardt on the inliers after the robust fit
model:                      # oca_bench.lit.I2PLitModule(**model, ...) / models.skeleton.I2PSkeleton
  grayscale: false          # OCA protocol: RGB input (true = the original MATR's grey input)
  image_channels: [128, 256, 512]
  fine_dim: 128
  point_init_dim: 64        # point channels 64..1024
  base_voxel_m: ${oc.select:..data.base_voxel_m,0.025}   # must equal the data pyramid's
  radius_factor: ${oc.select:..data.radius_factor,2.5}
  transformer_dim: 256
  transformer_heads: 4
  transformer_blocks: [self, cross, self, cross, self, cross]
  coarse_grid: [24, 32]
  num_levels: 3             # 768 + 192 + 48 = 1008 image nodes
  patch_stride: 2
  points_per_patch: 128
  min_node_size: 5
  gt_radius_3d: ${oc.select:..data.corr_radius_3d_m,0.0375}   # = the data GT pairs'
  gt_radius_2d: ${oc.select:..data.corr_radius_2d_px,8.0}
  loss:
    coarse: {matr_overlap_bug: false}
    fine:
      max_correspondences: 256
      positive_radius_3d: ${oc.select:....data.corr_radius_3d_m,0.0375}
      negative_radius_3d: 0.1
      positive_radius_2d: ${oc.select:....data.corr_radius_2d_px,8.0}
      negative_radius_2d: 12.0
