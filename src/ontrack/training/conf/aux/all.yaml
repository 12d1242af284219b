# All three (apply by fine-tuning a baseline: `ontrack finetune CKPT aux=all`).
type: all
preset: null
weights: {original: 1.0, alpha: 0.01, offroad: 1.0, direction: 5.0, diversity: 5.0}
margins: {offroad: 0.5, distance: 2.0, yaw: 1.0471975511965976, min_step: 0.05, feasibility: 2.0}
max_diversity_distance: 20.0
