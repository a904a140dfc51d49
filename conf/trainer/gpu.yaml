# One GPU (Lightning picks the device; set CUDA_VISIBLE_DEVICES to choose).
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
precision: 32-true
num_workers: 4
