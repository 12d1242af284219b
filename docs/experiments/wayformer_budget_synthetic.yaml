# Wayformer against AutoBots at five times Table I's budget (3000 steps): does the tiny
# Wayformer leave its input-independent anchors (docs/results/wayformer.md) when it trains
# longer? Measured over the three seeds (docs/results/wayformer_budget.md):
#   ontrack study docs/experiments/wayformer_budget_synthetic.yaml --out studies/wayformer_budget --jobs 2
name: wayformer_budget_synthetic
title: "Wayformer against AutoBots at 3000 steps on synthetic scenes (tiny)"
test_source: synthetic:500:100003
seeds: [0, 1, 2]
shared:
  - data.synthetic_scenes=2000
  - data.synthetic_seed=0
  - data.cache_dir=${out}/cache
  - data.val_fraction=0.1
  - trainer.enable_progress_bar=false
  - trainer.log_every_n_steps=50
  - trainer.limit_val_batches=4
  - trainer.checkpoint_every_n_steps=500
runs:
  - name: AutoBots (3000 steps)
    slug: autobots_3k
    overrides: [model=autobots_tiny, trainer.max_steps=3000, aux=none]
  - name: Wayformer (3000 steps)
    slug: wayformer_3k
    overrides: [model=wayformer_tiny, trainer.max_steps=3000, aux=none]
    baseline: autobots_3k
checks:
  - {row: wayformer_3k, metric: min_ade, change_at_most: 10}
