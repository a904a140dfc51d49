# @package _global_
# The paper's ablation of omega (experiments/ablation_omega.yaml, the same grid):
# Matr+OCA under the standard protocol, one job per value.
# `hydra.mode: MULTIRUN` makes the plain command launch the sweep:
#   python -m oca_bench +experiment=ablation_omega
defaults:
  - ablation
  - _self_

experiment:
  name: ablation_omega
  tables: [ablation_omega]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      oca.omega: 0.05,0.1,0.15,0.2
