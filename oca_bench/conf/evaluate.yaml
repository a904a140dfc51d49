# `python -m oca_bench.evaluate ckpt_path=PATH|RUN_ID|STAGE_KEY [data@target=OPTION target.root=DIR]
# [variants=[base,zero_oca]] [oca.*=...] [scale=NAME] [ckpt_format=matr_official]`: evaluate one
# trained checkpoint, nothing trained (oca_bench/run/evaluate.py). The same groups as
# conf/config.yaml; `python -m oca_bench.evaluate --help` lists them.
defaults:
  - paths: default
  - hydra: default
  - recipe: ???             # chosen by the scale (conf/scale/*.yaml); recipe=NAME overrides it
  - scale: cpu              # must fit the checkpoint's model (scale=smoke for a smoke stage)
  - baseline: null          # baseline=NAME: the baseline the checkpoint must be (a foreign one's)
  - oca: default            # OCA at test time, for the variants that insert it (oca, zero_oca)
  - data@target: null       # the test data; null: the test split of the checkpoint's own data
  - trainer: cpu
  - tracking: mlflow
  - _self_

seed: 7351
# labels of this command's runs (tags=[dev,first_try]): every run it opens gets the MLflow tag
# oca_bench.tags = "dev,first_try"; they change no key, run name or param
tags: []
# What to evaluate: a stage key of <paths.cache>/stages, an MLflow train run id (its
# oca_bench.checkpoint tag) or a path to a model.pt (a stage's, or a foreign checkpoint's).
ckpt_path: ???
# null: a checkpoint of oca_bench; matr_official: 2D3D-MATR's released weights
# (oca_bench.models.importers), which need baseline-less scale settings that fit them
ckpt_format: null
# The variants it is evaluated as (their eval_oca: OCA inserted at test or not), one eval run
# each; null: the checkpoint's own (oca where it trained with OCA, else base). Paired gains:
# each variant over ref where it is evaluated, else over base (e.g. [base,zero_oca]).
variants: null
# A foreign checkpoint's training dataset (seven_scenes for 2d3dmatr-7scenes.pth, rgbd_v2
# for 2d3dmatr-rgbdv2.pth): the protocol is standard on that dataset (the paper's Table 1 row
# where it prints one), zero_shot elsewhere; null: unknown (zero_shot, no paper cell). Only
# with ckpt_format: oca_bench's own checkpoints record what they trained on.
trained_on: null
# target: the data@target group's node (absent: the checkpoint's own test data)
experiment:
  name: evaluate            # the MLflow experiment (tracking.experiment_name)
cache:
  code_identity: true       # as in conf/config.yaml: the evaluation key holds the code's digest

hydra:
  job:
    name: evaluate
  help:
    app_name: oca_bench.evaluate
    header: |-
      oca_bench.evaluate: evaluate one trained checkpoint (no training), like
      lightning-hydra-template's eval.py; MLflow experiment `evaluate`, a parent run with the
      table, one eval run per variant and target, each evaluation cached.

      Usage: python -m oca_bench.evaluate ckpt_path=PATH|RUN_ID|STAGE_KEY [scale=NAME]
                                          [data@target=OPTION target.root=DIR]
                                          [variants=[base,zero_oca]] [oca.KEY=V ...]
                                          [ckpt_format=matr_official] [key=value ...]
    template: |-
      ${hydra.help.header}

      == Options (group=option) ==
      $APP_CONFIG_GROUPS
      ckpt_path   a stage key (paths.cache/stages/<key>), an MLflow train run id, or a
                  model.pt path
      ckpt_format null (oca_bench's own) | matr_official (2D3D-MATR's released weights)
      variants    null (the checkpoint's own) or a list, e.g. [base,zero_oca]: one eval run
                  each, with the paired gain of each over ref (else base)
      data@target the test data (seven_scenes, scannet, ..., synthetic); default: the test
                  split of the data the checkpoint was trained on
      scale       must fit the checkpoint's model (a smoke stage: scale=smoke)

      == Examples ==
      python -m oca_bench.evaluate ckpt_path=<stage key> scale=smoke
      python -m oca_bench.evaluate ckpt_path=<run id> 'variants=[base,zero_oca]'
      python -m oca_bench.evaluate ckpt_path=model.pt data@target=seven_scenes target.root=/data/7scenes

      == Outputs ==
      Everything goes under paths.outputs = ${paths.outputs}
        MLflow store  ${tracking.uri} (experiment evaluate)
        caches        ${paths.cache}/evals (evaluations); data ${paths.data}

      ${hydra.help.footer}
