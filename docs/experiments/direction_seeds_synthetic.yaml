# + Direction at alpha 0.01 over five training seeds: Table I's three seeds put its Direction
# change at -50.5% with an interval across seeds of [-88.1, -12.9], too wide to say whether
# the -50% target is met. Same rows, slugs and overrides as table1_synthetic.yaml, so its
# finished runs (seeds 0-2) are adopted by copying runs/<slug>-s<K>/ into this study:
#   mkdir -p studies/direction_seeds/runs
#   cp -r studies/table1/runs/autobots-s[012] studies/table1/runs/autobots_direction_a0.01-s[012] \
#       studies/direction_seeds/runs/
#   ontrack study docs/experiments/direction_seeds_synthetic.yaml --out studies/direction_seeds --jobs 2
name: direction_seeds_synthetic
title: "+ Direction (alpha 0.01) against AutoBots on synthetic scenes, tiny, 600 steps, 5 seeds"
test_source: synthetic:500:100003
seeds: [0, 1, 2, 3, 4]
shared:
  - data.synthetic_scenes=2000
  - data.synthetic_seed=0
  - data.cache_dir=${out}/cache
  - data.val_fraction=0.1
  - trainer.enable_progress_bar=false
  - trainer.log_every_n_steps=50
  - trainer.limit_val_batches=4
  - trainer.checkpoint_every_n_steps=200
runs:
  - name: AutoBots
    slug: autobots
    overrides: [model=autobots_tiny, trainer.max_steps=600, aux=none]
  - name: AutoBots + Direction (alpha 0.01)
    slug: autobots_direction_a0.01
    overrides: [model=autobots_tiny, trainer.max_steps=600, aux=direction, aux.weights.alpha=0.01]
checks:
  - {row: autobots_direction_a0.01, metric: direction, change_at_most: -50}
  - {row: autobots_direction_a0.01, metric: min_ade, change_at_most: 2}
  - {row: autobots_direction_a0.01, metric: min_ade, change_at_most: 0, compare: low}
