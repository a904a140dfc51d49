# @package _global_
# No debugging: the default. debug=fdr | limit | overfit shorten the training through Lightning's
# Trainer arguments (conf/debug/*.yaml, each starting from this file); those arguments enter the
# stage keys, so a debug run never reuses, nor is reused as, a real run's stage.
debug:
  name: null          # the debug option (fdr, limit, overfit); null = a real run
  note: null          # printed under a debug run's tables (its parent run's oca_bench.debug tag)
  # test hook (used by the test-suite; leave empty): make one stage's loss non-finite
  nan_stage: null     # a stage name such as "matr/pretrain" -> its weights are poisoned with NaN
