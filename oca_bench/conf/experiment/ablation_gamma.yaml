# @package _global_
# The paper's ablation of gamma (experiments/ablation_gamma.yaml, the same grid):
# Matr+OCA under the standard protocol, one job per value.
# `hydra.mode: MULTIRUN` makes the plain command launch the sweep:
#   python -m oca_bench +experiment=ablation_gamma
defaults:
  - ablation
  - _self_

experiment:
  name: ablation_gamma
  tables: [ablation_gamma]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      oca.gamma: 1.0,2.0,4.0,8.0
