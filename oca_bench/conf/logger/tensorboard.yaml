# logger=tensorboard: Lightning's TensorBoardLogger beside MLflow (needs the tensorboard package:
# pip install -e ".[tensorboard]"). Each train run writes its events to
# <save_dir>/<stage, '/' as '-'>/<MLflow run id>/ (tag oca_bench.logger.tensorboard);
# `tensorboard --logdir <save_dir>` shows them. Rule: changes no number, no key, no run name.
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.outputs}/logs/tensorboard
  default_hp_metric: false   # no hp_metric placeholder (stages have no validation metric)
