job:
  name: oca_bench
  chdir: false
  config:
    override_dirname:
      exclude_keys:
        - paths.outputs
        - experiment
        - +experiment
        - scale
run:
  dir: ${paths.outputs}/runs/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.outputs}/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
callbacks:
  # creates the MLflow store + the sweep's parent run before jobs start; builds tables at the end
  mlflow_parent:
    _target_: oca_bench.sweep.MultirunCallback
