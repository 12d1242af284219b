# One CPU process (the default).
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true     # or bf16-mixed
max_epochs: 8
max_steps: -1
val_check_interval: null
check_val_every_n_epoch: 1
limit_val_batches: 1.0
log_every_n_steps: 10
checkpoint_every_n_steps: 50
deterministic: false
num_threads: 1          # torch threads per process; 1 is fastest for small models on shared CPUs
enable_progress_bar: true
