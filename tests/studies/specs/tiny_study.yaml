# A tiny study for the tests: two training seeds, a baseline, a fine-tuned control and a
# fine-tuned + Diversity row compared with the control; 2 training steps each.
name: tiny_study
title: Tiny study (tests)
test_source: synthetic:6:4242
seeds: [0, 1]
shared:
  - model=autobots_tiny
  - data.synthetic_scenes=12
  - data.batch_size=6
  - data.val_fraction=0.5
  - data.cache_dir=${out}/cache
  - trainer.enable_progress_bar=false
  - trainer.max_steps=2
  - trainer.num_threads=1
runs:
  - {name: Tiny, slug: tiny, overrides: [aux=none]}
  - {name: Tiny (ft), slug: tiny_ft, overrides: [finetune.max_steps=1, aux=none], finetune_from: tiny}
  - name: Tiny + Diversity (ft)
    slug: tiny_diversity_ft
    overrides: [finetune.max_steps=1, aux=diversity, aux.weights.alpha=0.05]
    finetune_from: tiny
    baseline: tiny_ft
checks:
  - {row: tiny_diversity_ft, metric: offroad, change_at_most: 1000000}
  - {row: tiny_ft, metric: min_ade, change_at_least: 1000000}
