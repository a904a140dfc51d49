# @package _global_
# hparams_search=oca_zero_shot: Optuna tunes OCA's tau, gamma and omega (conf/oca/) of Matr+Zero-OCA
# (OCA inserted at test time into Matr+Ref: the stages train once, in the first trial, and every
# other trial only evaluates) on the source's validation pairs, maximising val/IR:
#   python -m oca_bench hparams_search=oca_zero_shot [scale=cpu] [hydra.sweeper.n_trials=20]
#   (variant=oca tunes the trained X+OCA instead: each trial trains its continue stage;
#    baseline=NAME tunes another baseline; optimized_metric=val/RR another metric)
# Needs the Optuna sweeper: pip install -e ".[search]". Each trial is a job of one sweep: its runs
# are children of the sweep's parent run, its eval run holds the trial's oca.* params and
# search/objective; the parent gets best.* params, search/best_value and a table of the trials.
# Rule: a search evaluates on validation pairs only (scale.eval.split: val, checked by the
# config's validation): it never reads a test pair; the validation metrics are val/<M>, and the
# split enters the evaluation keys (a validation result never stands for a test one).
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
  - override /baseline: matr
  - override /variant: zero_oca

# what each trial returns to the sweeper: the inlier ratio, graded where a few validation pairs
# give RR in coarse steps (val/RR, val/FMR, ...: SEARCH_METRICS of oca_bench/config/schema.py)
optimized_metric: val/IR

experiment:
  name: oca_zero_shot_search
  protocol: standard
  baselines: ["${baseline.name}"]
  variants: ["${variant.name}"]
  targets: [source]          # the source's validation split (scale.eval.split below)
  tables: []
  seeds: null                # one chain, the run's seed
  min_test_pairs: 1          # validation pairs at least, checked before anything trains

scale:
  eval:
    split: val               # the evaluated split: validation, never test

hydra:
  mode: MULTIRUN
  sweeper:
    direction: maximize
    study_name: oca_zero_shot
    storage: null            # in memory; the trials live in MLflow
    n_trials: 20
    n_jobs: 1                # trials one after another (they share the stages)
    sampler:
      seed: 1234
      n_startup_trials: 10
    params:
      oca.tau: interval(0.0, 0.3)
      oca.gamma: interval(0.5, 4.0)
      oca.omega: interval(0.0, 1.0)
