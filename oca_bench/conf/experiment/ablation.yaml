# @package _global_
# One Matr+OCA cell under the standard protocol; sweep it with Hydra, e.g.
#   python -m oca_bench +experiment=ablation -m oca.T=1,2,3,4,5
# The shared pretraining stage (tau = 0) is trained once and reused by every job.
defaults:
  - override /baseline: matr
  - override /variant: oca

experiment:
  name: ablation
  protocol: standard
  baselines: [matr]
  variants: [oca]
  targets: [source]
  tables: []
  seeds: null              # training seeds, one chain each (e.g. [0,1,2]); null = the run's seed
  sweep_params: [oca.T, oca.tau, oca.gamma, oca.omega]
