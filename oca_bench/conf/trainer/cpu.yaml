# Lightning Trainer settings (CPU, the default).
accelerator: cpu
devices: 1
strategy: auto
precision: 32-true
num_threads: null          # torch.set_num_threads; null = torch's default (recorded as the
                           # train runs' env/torch_threads param: results depend on it)
num_workers: 0             # DataLoader workers
log_every_n_steps: 10
enable_progress_bar: true
gradient_clip_val: null
# torch.use_deterministic_algorithms on: every CPU op of the five baselines has a deterministic
# kernel (an op without one would raise). Same-machine reruns give identical weights and
# records (tests/test_reproducible.py): see oca_bench/determinism.py.
deterministic: true
