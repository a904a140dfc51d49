# @package _global_
# The paper's ablation of tau (experiments/ablation_tau.yaml, the same grid):
# Matr+OCA under the standard protocol, one job per value.
# `hydra.mode: MULTIRUN` makes the plain command launch the sweep:
#   python -m oca_bench +experiment=ablation_tau
defaults:
  - ablation
  - _self_

experiment:
  name: ablation_tau
  tables: [ablation_tau]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      oca.tau: 0.05,0.1,0.15,0.2,0.25
