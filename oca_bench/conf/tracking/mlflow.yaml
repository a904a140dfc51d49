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
# where the progress bars are off (stdout not a terminal: a log file, a pipe; or
# trainer.enable_progress_bar=false) each stage logs a line every progress_every_s seconds and
# every progress_every_n_steps optimiser steps, whichever comes first (null: not by that one),
# and one at each epoch's end: epoch, step/steps, mean loss since the last line, steps/s, ETA.
# By time by default: a step lasts milliseconds (smoke) to seconds (paper scale on a CPU), so
# a step count floods the log or says nothing for minutes. They change what is printed only.
progress_every_n_steps: null
progress_every_s: 60
# What the printed tables show beyond the paper's columns (the console, tables/<name>.md, the
# parent's description; never the CSV, JSON or plots). table_metrics: metrics of IR, RR, FMR,
# PIR, RRE, RTE, time_s; those a table does not print go into a second table "Other metrics"
# under it (RRE / RTE: over registered pairs only, lower is better); [] = the paper's table
# alone, as before. table_p_values: p columns beside the gains. Neither changes a number or key.
table_metrics: []
table_p_values: false
# the tables' plots on the parent run (plots/<table>_summary.png, _gains.png, an ablation's
# curves); false: the tables without their plots (the suite's end-to-end runs). No number or key
table_plots: true
