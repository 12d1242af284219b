# @package _global_
# Wayformer tiny (tests, smoke runs); AdamW, one-cycle schedule peaking at 2e-4, clip 5.
model:
  name: wayformer
  preset: tiny
  kwargs: {}
optim:
  name: adamw
  lr: 2.0e-4
  weight_decay: 0.01
  schedule: onecycle
  milestones: []
  gamma: 0.5
  interval: step
  pct_start: 0.1
  clip: 5.0
