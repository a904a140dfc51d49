# @package _global_
# No debugging: the default. debug=fdr | limit | overfit shorten the training through Lightning's
# Trainer arguments (conf/debug/*.yaml, each starting from this file); those arguments enter the
# stage keys, so a debug run never reuses, nor is reused as, a real run's stage.
debug:
  name: null          # the debug option (fdr, limit, overfit); null = a real run
  note: null          # printed under a debug run's tables (its parent run's oca_bench.debug tag)
  # the synthetic data a debug run generates: at most this many scenes, sequences per scene and
  # frames per sequence (null: the scale's sizes). Smaller than the scale's, it is generated
  # into a folder of its own (<domain>-<format>-<scale>-<scenes>x<sequences>x<frames>) and its
  # sizes enter the data identity: a debug run never generates, replaces or reuses the
  # scale's full-size data (scale=cpu's took ~50 s before debug=fdr's one batch)
  synthetic: null
  # test hook (used by the test-suite; leave empty): make one stage's loss non-finite
  nan_stage: null     # a stage name such as "matr/pretrain" -> its weights are poisoned with NaN
