# logger=csv: Lightning's CSVLogger beside MLflow. Each train run writes
# <save_dir>/<stage, '/' as '-'>/<MLflow run id>/metrics.csv (train/loss, lr-*, epoch, step)
# and hparams.yaml; the run's tag oca_bench.logger.csv holds that folder. Rule: changes no
# number, no key, no run name (as every logger option).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.outputs}/logs/csv
