# oca_bench primary config. Select what to run with `experiment=NAME` (or `+experiment=NAME`):
# standard, fine_tuning, zero_shot, ablation, ablation_T, ablation_tau, ablation_gamma,
# ablation_omega, runtime, propagation_methods, ablation_design, failure_textureless.
# `python -m oca_bench --help` lists every option.
defaults:
  - _self_
  - paths: default
  - hydra: default
  - recipe: ???             # chosen by the scale (conf/scale/*.yaml); recipe=NAME overrides it
  - scale: cpu
  - baseline: null          # one baseline's node, selected by the experiments of one baseline
  - variant: null           # (ablation, runtime) or with baseline=NAME; see below
  - oca: default
  - data@source: synthetic
  - trainer: cpu
  - tracking: mlflow
  - debug: none             # debug=fdr | limit | overfit shorten the training (conf/debug/)
  - logger: mlflow          # logger=csv | tensorboard | many_loggers: Lightning loggers beside
                            # MLflow (always on); they change no number, key or run name
  - hparams_search: null    # hparams_search=oca_zero_shot: an Optuna search on validation pairs
  - optional local: default # conf/local/default.yaml (git-ignored): this machine's paths and
                            # threads; absent: nothing (docs/usage.md "Machine settings")

seed: 7351
# labels of this command's runs (tags=[dev,first_try]): every run it opens gets the MLflow tag
# oca_bench.tags = "dev,first_try"; they change no key, run name or param
tags: []
# Set by the experiment files (conf/experiment/); `python -m oca_bench` without one exits with a
# clear message. `targets` (name -> data config) are added by the experiments that test on other
# datasets; `source` is the training dataset (synthetic 7-Scenes-like scenes by default).
# `recipe` (the recipe's name, a string) is set by the recipe file (conf/recipe/).
experiment: null
targets: {}
# An experiment runs the baselines and variants of experiment.baselines / experiment.variants
# (their conf/baseline, conf/variant files). `baseline` / `variant` hold one option's node only
# where one is selected (baseline=flow_i2p, or an experiment of one baseline such as ablation):
# its command-line overrides (baseline.adapter.tau=0.3) apply to that baseline. null: none.
baseline: null
variant: null
# The stage and evaluation caches (cache/stages, cache/evals under paths.outputs). Every key
# holds the digest of the code that computes it (oca_bench/code_identity.py), so a code change
# retrains and re-evaluates. code_identity: false reuses, where a key has nothing cached, the
# newest checkpoint / evaluation of the same stage or cell made by other code: only for a change
# known to change no number; the tables then say how much was reused that way.
cache:
  code_identity: true
