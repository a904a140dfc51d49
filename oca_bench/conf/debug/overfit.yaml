# @package _global_
# debug=overfit: every stage trains 20 epochs on the same 3 batches (Lightning's overfit_batches,
# no shuffling): its training loss (MLflow, train/loss_epoch) should fall towards 0. Evaluations
# test 3 pairs.
#   python -m oca_bench experiment=ablation debug=overfit variant=base
defaults:
  - none

debug:
  name: overfit
  note: >-
    debug=overfit: a debug run (20 epochs on the same 3 batches, 3 test pairs); these numbers
    check the pipeline only, they measure nothing.
  # smoke-size synthetic data (conf/debug/none.yaml): all the debug run reads is a few pairs
  synthetic: {scenes: 2, sequences_per_scene: 2, frames: 40}

trainer:
  max_epochs: 20
  overfit_batches: 3

scale:
  eval:
    max_test_pairs: 3
