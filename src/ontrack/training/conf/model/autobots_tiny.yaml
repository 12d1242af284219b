# @package _global_
# AutoBots-Ego tiny (tests, smoke runs); Adam 7.5e-4 halved at epochs 10-50, clip 5.
model:
  name: autobots
  preset: tiny
  kwargs: {}
optim:
  name: adam
  lr: 7.5e-4
  weight_decay: 0.0
  schedule: multistep
  milestones: [10, 20, 30, 40, 50]
  gamma: 0.5
  interval: epoch
  pct_start: 0.1
  clip: 5.0
