# @package _global_
# Tables 2-4: pretrained on the source, fine-tuned on each target's training split (train:test =
# 1:10) and tested on its test split.
defaults:
  - /data@targets.rgbd_v2: synthetic
  - /data@targets.tum: synthetic
  - /data@targets.scannet: synthetic

targets:
  rgbd_v2:
    format: rgbd_v2
    domain: rgbd_v2_like
  tum:
    format: tum
    domain: tum_like
  scannet:
    format: scannet
    domain: scannet_like

experiment:
  name: fine_tuning
  protocol: fine_tuning
  baselines: [matr, flow_i2p, bridge, ca_i2p, ldf_i2p]
  variants: [base, ref, oca]
  targets: [rgbd_v2, tum, scannet]
  tables: [fine_tuning_rgbd_v2, fine_tuning_tum, fine_tuning_scannet]
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
