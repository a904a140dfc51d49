# Several GPUs on one node with DistributedDataParallel (batch size 1 per process, as MATR).
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: -1
strategy: ddp
num_workers: 4
