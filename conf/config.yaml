# oca_bench primary config. Select what to run with `+experiment=NAME`
# (standard, fine_tuning, zero_shot, ablation, ablation_T, ablation_tau, ablation_gamma,
# ablation_omega, runtime).
defaults:
  - paths: default
  - hydra: default
  - scale: cpu
  - baseline: matr
  - variant: base
  - oca: default
  - data@source: synthetic
  - data@target: synthetic
  - trainer: cpu
  - tracking: mlflow
  - _self_

seed: 7351
# Set by the experiment files; `python -m oca_bench` without one exits with a clear message.
experiment: null
