# @package _global_
# A small AutoBots-Ego (CPU default): d_model 64, 1 + 1 blocks; the paper's optimiser.
model:
  name: autobots
  preset: tiny
  kwargs:
    d_model: 64
    num_heads: 4
    d_ff: 128
    map_hidden: 32
    encoder_layers: 1
    decoder_layers: 1
    dropout: 0.0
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
