# @package _global_
# One Matr+OCA cell under the standard protocol; sweep it with Hydra, e.g.
#   python -m oca_bench +experiment=ablation -m oca.T=1,2,3,4,5
# The shared pretraining stage (tau = 0) is trained once and reused by every job. One baseline
# and one variant, selected below: baseline=NAME picks another, baseline.adapter.KEY=V tunes it.
defaults:
  - override /baseline: matr
  - override /variant: oca

experiment:
  name: ablation
  protocol: standard
  baselines: ["${baseline.name}"]   # the selected one: baseline=flow_i2p ablates Flow-I2P+OCA
  variants: ["${variant.name}"]
  targets: [source]
  tables: []
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  min_test_pairs: 1        # each target's test pairs at least, checked before anything trains
  sweep_params: [oca.T, oca.tau, oca.gamma, oca.omega]
