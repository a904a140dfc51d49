# @package _global_
# debug=limit: every stage trains on 3 batches per epoch (its own epoch count), every evaluation
# tests 3 pairs (scale.eval.max_test_pairs, the same pairs for every variant).
#   python -m oca_bench experiment=zero_shot debug=limit
defaults:
  - none

debug:
  name: limit
  note: >-
    debug=limit: a debug run (3 training batches per epoch, 3 test pairs); these numbers check
    the pipeline only, they measure nothing.
  # smoke-size synthetic data (conf/debug/none.yaml): all the debug run reads is a few pairs
  synthetic: {scenes: 2, sequences_per_scene: 2, frames: 40}

trainer:
  limit_train_batches: 3

scale:
  eval:
    max_test_pairs: 3
