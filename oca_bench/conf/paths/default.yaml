# Everything a run writes lives under `outputs` (git-ignored): MLflow store, artifacts, stage
# cache, Hydra run dirs, generated synthetic data.
root: ${oc.env:OCA_BENCH_ROOT,${oca_root:}}
outputs: ${paths.root}/outputs
cache: ${paths.outputs}/cache
data: ${paths.outputs}/data
