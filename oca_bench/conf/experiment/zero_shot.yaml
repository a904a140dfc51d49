# @package _global_
# Table 5: zero-shot generalisation. Train on the source (7-Scenes; synthetic 7-Scenes-like scenes
# by default) and test on ScanNet without any fine-tuning.
#   python -m oca_bench +experiment=zero_shot [source.root=/data/7scenes targets.scannet.root=/data/scannet]
defaults:
  - /data@targets.scannet: synthetic

targets:
  scannet:
    format: scannet
    domain: scannet_like

experiment:
  name: zero_shot
  protocol: zero_shot
  baselines: [matr, flow_i2p, bridge, ldf_i2p]
  variants: [ref, oca, zero_oca]
  targets: [scannet]
  tables: [zero_shot]
  # training seeds, one chain each; null = the run's seed. The scale's: scale=cpu [0,1,2]
  # (`make run`), smoke / paper / cpu_real null
  seeds: ${scale.train.seeds}
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
