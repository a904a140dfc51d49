# Everything a run writes lives under `outputs` (git-ignored): MLflow store, artifacts, stage
# cache, Hydra run dirs, generated synthetic data. An empty or blank path, or the filesystem root
# (paths.outputs= , paths.outputs=/), is a usage error: nothing is written into /.
root: ${oc.env:OCA_BENCH_ROOT,${oca_root:}}
outputs: ${paths.root}/outputs
cache: ${paths.outputs}/cache
data: ${paths.outputs}/data
