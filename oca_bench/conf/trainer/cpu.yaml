# Lightning Trainer settings (CPU, the default).
accelerator: cpu
devices: 1
strategy: auto
precision: 32-true
num_threads: null          # torch.set_num_threads; null = torch's default (recorded as the
                           # train runs' env/torch_threads param: results depend on it)
num_workers: 0             # DataLoader workers
processes: 1               # cell groups (one chain each) run in this many processes at once, each
                           # with num_threads torch threads (null: 1); 1 = in this process.
                           # Changes the wall time and the threads stages train with, no key
log_every_n_steps: 10
enable_progress_bar: null  # one bar per stage and evaluation; null = on when stdout is a terminal
gradient_clip_val: null
# torch.use_deterministic_algorithms on: every CPU op of the five baselines has a deterministic
# kernel (an op without one would raise). Same-machine reruns give identical weights and
# records (tests/test_reproducible.py): see oca_bench/determinism.py.
deterministic: true

# Every other argument of lightning.Trainer, set on the command line without `+`
# (`trainer.limit_train_batches=3`); null = Lightning's default (not passed). An argument that
# changes what a stage trains enters the stage key when set (oca_bench.run.chain.STAGE_TRAINER_ARGS;
# precision and gradient_clip_val above too), so a shortened run never reuses or overwrites a
# normal stage; the others change no key. conf/debug/ sets some of them (debug=fdr|limit|overfit).
max_epochs: null           # replaces the epoch count of every stage (scale.train.epochs_*, and
                           # a two-stage baseline's second stage); the lr decay follows it
fast_dev_run: null         # stage key: 1 batch of each stage and of each evaluation
max_steps: null            # stage key
min_epochs: null           # stage key
min_steps: null            # stage key
max_time: null             # stage key ("DD:HH:MM:SS")
limit_train_batches: null  # stage key: an int = batches per epoch, a float = their fraction
overfit_batches: null      # stage key
accumulate_grad_batches: null     # stage key
gradient_clip_algorithm: null     # stage key (norm | value)
reload_dataloaders_every_n_epochs: null   # stage key
sync_batchnorm: null       # stage key
plugins: null              # stage key
limit_test_batches: null   # evaluation key (scale.eval.max_test_pairs picks the test pairs)
num_nodes: null
benchmark: null
inference_mode: null
use_distributed_sampler: null
profiler: null             # simple | advanced | pytorch
detect_anomaly: null
enable_autolog_hparams: null
model_registry: null
# stages train without a validation loader: these change nothing
limit_val_batches: null
val_check_interval: null
check_val_every_n_epoch: null
limit_predict_batches: null
