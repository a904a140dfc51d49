# Several GPUs on one node with DistributedDataParallel (batch size 1 per process, as MATR).
# `ddp_spawn`: the training processes are spawned for each stage's fit, so the experiment
# itself (stage locks, MLflow, evaluation) runs once, in the launching process; plain `ddp`
# would re-execute the whole command in every rank.
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: -1
strategy: ddp_spawn
num_workers: 4
# off on GPUs: the bilinear resize's backward (skeleton) has no deterministic CUDA kernel, and
# Lightning's `deterministic: true` raises there. ("warn" = deterministic kernels where CUDA has
# them, a warning for the others; needs experiment.trainer_kwargs to pass the string through.)
deterministic: false
