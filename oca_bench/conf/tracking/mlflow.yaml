# MLflow: one SQLite file with absolute paths (never the legacy file store).
uri: sqlite:///${paths.outputs}/mlflow.db
artifact_root: ${paths.outputs}/mlartifacts
experiment_name: ${experiment.name}
# plots per evaluated cell: correspondence overlays for this many test pairs
overlay_pairs: 3
