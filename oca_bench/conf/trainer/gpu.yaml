# One GPU (Lightning picks the device; set CUDA_VISIBLE_DEVICES to choose).
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
precision: 32-true
num_workers: 4
# off on GPUs: the bilinear resize's backward (skeleton) has no deterministic CUDA kernel, and
# Lightning's `deterministic: true` raises there. ("warn" = deterministic kernels where CUDA has
# them, a warning for the others; needs experiment.trainer_kwargs to pass the string through.)
deterministic: false
