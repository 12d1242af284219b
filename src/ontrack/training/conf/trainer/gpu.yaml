# One GPU, mixed precision (the auxiliary losses always run in float32).
accelerator: gpu
devices: 1
num_nodes: 1
strategy: auto
precision: 16-mixed
max_epochs: 100
max_steps: -1
val_check_interval: null
check_val_every_n_epoch: 1
limit_val_batches: 1.0
log_every_n_steps: 50
checkpoint_every_n_steps: 1000
deterministic: false
num_threads: 0
enable_progress_bar: true
