# Distributed data parallel: trainer.devices per node, trainer.num_nodes nodes.
# data.batch_size is per process. On CPU: trainer.accelerator=cpu trainer.precision=32-true.
accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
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
