# oca_bench primary config. Select what to run with `+experiment=NAME`
# (standard, fine_tuning, zero_shot, ablation, ablation_T, ablation_tau, ablation_gamma,
# ablation_omega, runtime).
defaults:
  - paths: default
  - hydra: default
  - recipe: ???             # chosen by the scale (conf/scale/*.yaml); recipe=NAME overrides it
  - scale: cpu
  - baseline: matr
  - variant: base
  - oca: default
  - data@source: synthetic
  - trainer: cpu
  - tracking: mlflow
  - _self_

seed: 7351
# Set by the experiment files (conf/experiment/); `python -m oca_bench` without one exits with a
# clear message. `targets` (name -> data config) are added by the experiments that test on other
# datasets; `source` is the training dataset (synthetic 7-Scenes-like scenes by default).
# `recipe` (the recipe's name, a string) is set by the recipe file (conf/recipe/).
experiment: null
targets: {}

# Test hooks (used by the test-suite; leave empty): make one stage's loss non-finite.
debug:
  nan_stage: null     # a stage name such as "matr/pretrain" -> its weights are poisoned with NaN
