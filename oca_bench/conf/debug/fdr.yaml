# @package _global_
# debug=fdr: Lightning's fast_dev_run, one batch of every stage's training and of every
# evaluation: does the command run end to end? Its numbers mean nothing.
#   python -m oca_bench experiment=standard debug=fdr experiment.baselines=[matr]
defaults:
  - none

debug:
  name: fdr
  note: >-
    debug=fdr: a debug run (Lightning's fast_dev_run: one batch per stage and per evaluation);
    these numbers check the pipeline only, they measure nothing.
  # smoke-size synthetic data (conf/debug/none.yaml): all the debug run reads is a few pairs
  synthetic: {scenes: 2, sequences_per_scene: 2, frames: 40}

trainer:
  fast_dev_run: true
