# @package _global_
# The paper's ablation of T (experiments/ablation_T.yaml, the same grid):
# Matr+OCA under the standard protocol, one job per value.
# `hydra.mode: MULTIRUN` makes the plain command launch the sweep:
#   python -m oca_bench +experiment=ablation_T
defaults:
  - ablation
  - _self_

experiment:
  name: ablation_T
  tables: [ablation_T]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      oca.T: 1,2,3,4,5
