# MLflow: one SQLite file with absolute paths (never the legacy file store). MLFLOW_TRACKING_URI
# in the environment (e.g. http://127.0.0.1:5000, a running `mlflow server`) replaces it; the
# artifact root below is still where new experiments put their artifacts.
uri: ${oc.env:MLFLOW_TRACKING_URI,'sqlite:///${paths.outputs}/mlflow.db'}
artifact_root: ${paths.outputs}/mlartifacts
experiment_name: ${experiment.name}
# plots per evaluated cell: correspondence overlays for this many test pairs
overlay_pairs: 3
# MLflow's system metrics (system/cpu_*, system/system_memory_*, system/disk_*, system/network_*,
# system/gpu_*) on every train run while it trains, one sample per interval (+ one at the end);
# the environment's MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL overrides the interval
system_metrics: true
system_metrics_interval_s: 10
# also copy each stage's checkpoint (the cached model.pt) into its train run's artifacts
# (checkpoint/model.pt); off: the run has its path and SHA-256 (tags oca_bench.checkpoint,
# oca_bench.checkpoint_sha256) and checkpoint/meta.json only
log_checkpoints: false
