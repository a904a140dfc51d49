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

trainer:
  fast_dev_run: true
