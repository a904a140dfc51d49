# Lightning Trainer settings (CPU, the default).
accelerator: cpu
devices: 1
strategy: auto
precision: 32-true
num_threads: null          # torch.set_num_threads; null = torch's default
num_workers: 0             # DataLoader workers
log_every_n_steps: 10
enable_progress_bar: true
gradient_clip_val: null
deterministic: false
