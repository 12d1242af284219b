#!/usr/bin/env bash
# Output snapshot of the evaluation commands, for before/after equivalence checks.
#
#   bash scripts/output_snapshot.sh OUT [CKPT]
#
# Runs a fixed set of `ontrack` commands (the command-line interface only) on one Argoverse 2
# sensor log of $ONTRACK_SAMPLE_DATA (139 samples) and writes every output file under OUT (a new
# or empty directory):
#
#   model.ckpt                      the tiny checkpoint scored below: CKPT when given (reuse the
#                                   reference run's, so that two snapshots differ only by the
#                                   evaluation code), else trained here for 2 steps
#   samples.parquet                 ontrack data export of the source
#   cv_predictions.parquet          constant-velocity AV2 submission made from the export
#                                   (pyarrow / numpy only, as tests/evaluation/conftest.py does)
#   eval/{ckpt,ckpt_attack,cv}/     ontrack evaluate: the checkpoint, with three attack
#                                   variants, and the predictions file
#   stdout/                         the printed outputs that are results (evaluate --json,
#                                   report tables)
#   report/                         ontrack report in md, csv and tex
#   study/                          ontrack study of a tiny spec (3 rows x 2 seeds, 2 steps each,
#                                   attack, curve and checks), written into OUT/study.yaml
#   plots/                          ontrack plot: worst samples, an attacked sample, the curve
#                                   (study/curve.png is the study's own)
#   logs/                           each command's stdout and stderr (not compared)
#
# Compare two snapshots with `python scripts/compare_outputs.py A B`. Which `ontrack` runs is
# whichever the environment gives (in a worktree: PYTHONPATH=$PWD/src); the log says which.
# The read cache is a private temporary directory, so that every snapshot reads the source
# files once, the same way.
set -euo pipefail

if [[ $# -lt 1 || $# -gt 2 ]]; then
    echo "usage: $0 OUT [CKPT]" >&2
    exit 2
fi
: "${ONTRACK_SAMPLE_DATA:?set ONTRACK_SAMPLE_DATA to the shared sample data}"
SOURCE="$ONTRACK_SAMPLE_DATA/argoverse2/logs/7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
if [[ ! -d "$SOURCE" ]]; then
    echo "$SOURCE: not a directory (ONTRACK_SAMPLE_DATA=$ONTRACK_SAMPLE_DATA)" >&2
    exit 2
fi

OUT="$1"
CKPT="${2:-}"
if [[ -n "$CKPT" && ! -f "$CKPT" ]]; then
    echo "$CKPT: no such checkpoint" >&2
    exit 2
fi
if [[ -e "$OUT" && -n "$(ls -A "$OUT")" ]]; then
    echo "$OUT: exists and is not empty (a snapshot is written into a new directory)" >&2
    exit 2
fi
mkdir -p "$OUT/logs" "$OUT/eval" "$OUT/stdout" "$OUT/report" "$OUT/plots"
OUT="$(cd "$OUT" && pwd)"
if [[ -n "$CKPT" ]]; then
    CKPT="$(cd "$(dirname "$CKPT")" && pwd)/$(basename "$CKPT")"
fi

# Same threads, hashing and backend in every snapshot; a private read cache and scratch space.
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONHASHSEED=0 MPLBACKEND=Agg COLUMNS=100
unset ONTRACK_NO_READ_CACHE
SCRATCH="$(mktemp -d "${TMPDIR:-/tmp}/ontrack-snapshot.XXXXXX")"
trap 'rm -rf "$SCRATCH"' EXIT
export ONTRACK_CACHE_DIR="$SCRATCH/read-cache"

CODE_DIR="$(python -c 'import ontrack, pathlib; print(pathlib.Path(ontrack.__file__).parent)')"

# Every path below is relative to OUT, so that the outputs name the same paths in every snapshot.
cd "$OUT"

SNAPSHOT_START=$(date +%s.%N)

# seconds_since START: the wall time since START (a date +%s.%N value), one decimal.
seconds_since() {
    awk -v start="$1" -v end="$(date +%s.%N)" 'BEGIN { printf "%6.1f", end - start }'
}

# step NAME CMD...: runs CMD with its stdout and stderr in logs/NAME.log; prints its wall time.
step() {
    local name="$1" start
    shift
    start=$(date +%s.%N)
    if ! "$@" >"logs/$name.log" 2>&1; then
        echo "step $name failed: $*" >&2
        tail -n 20 "logs/$name.log" >&2
        exit 1
    fi
    printf '%-22s %s s\n' "$name" "$(seconds_since "$start")"
}

# step_stdout NAME FILE CMD...: as step, but stdout is a result kept in FILE.
step_stdout() {
    local name="$1" file="$2" start
    shift 2
    start=$(date +%s.%N)
    if ! "$@" >"$file" 2>"logs/$name.log"; then
        echo "step $name failed: $*" >&2
        tail -n 20 "logs/$name.log" >&2
        exit 1
    fi
    printf '%-22s %s s\n' "$name" "$(seconds_since "$start")"
}

{
    echo "snapshot of: $CODE_DIR"
    echo "commit: $(git -C "$CODE_DIR" rev-parse HEAD 2>/dev/null || echo unknown)" \
        "($(git -C "$CODE_DIR" status --short 2>/dev/null | wc -l) changed files)"
    echo "source: $SOURCE"
    echo "checkpoint: ${CKPT:-trained here}"
    echo "started: $(date -Is); $(uptime)"
} >logs/snapshot.txt
cat logs/snapshot.txt

# --- the checkpoint --------------------------------------------------------------------------
if [[ -n "$CKPT" ]]; then
    cp "$CKPT" model.ckpt
    echo "checkpoint: reused $CKPT"
else
    step train ontrack train model=autobots_tiny data.synthetic_scenes=8 data.batch_size=4 \
        trainer.max_steps=2 trainer.enable_progress_bar=false trainer.num_threads=1 \
        "run_dir=$SCRATCH/train"
    cp "$SCRATCH/train/checkpoints/last.ckpt" model.ckpt
fi

# --- what to predict, and constant-velocity predictions of it --------------------------------
step export ontrack data export "$SOURCE" --out samples.parquet
step cv_predictions python - samples.parquet cv_predictions.parquet <<'PY'
"""Six constant-velocity modes per exported sample, as an outside user would write them."""
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

MODES = ((1.0, 0.0, 0.3), (0.7, 0.0, 0.15), (1.3, 0.0, 0.15), (1.0, 0.12, 0.15),
         (1.0, -0.12, 0.15), (0.0, 0.0, 0.1))
export = pq.read_table(sys.argv[1])
hx, hy = export.column("history_x").to_pylist(), export.column("history_y").to_pylist()
hv, yaw = export.column("history_valid").to_pylist(), export.column("yaw").to_numpy()
t = np.arange(1, 61) * 0.1
rows = {k: [] for k in ("scenario_id", "track_id", "sample_id", "probability",
                        "predicted_trajectory_x", "predicted_trajectory_y")}
keys = zip(export.column("scenario_id").to_pylist(), export.column("track_id").to_pylist(),
           export.column("sample_id").to_pylist())
for i, (scenario, track, sample) in enumerate(keys):
    x, y, v = np.asarray(hx[i]), np.asarray(hy[i]), np.asarray(hv[i])
    vel = np.array([x[-1] - x[-2], y[-1] - y[-2]]) / 0.1 if v[-1] and v[-2] else np.zeros(2)
    speed = float(np.hypot(*vel))
    heading = float(np.arctan2(vel[1], vel[0])) if speed > 0.2 else float(yaw[i])
    for factor, offset, probability in MODES:
        d = np.array([np.cos(heading + offset), np.sin(heading + offset)])
        mode = np.array([x[-1], y[-1]]) + factor * speed * t[:, None] * d
        for key, value in (("scenario_id", scenario), ("track_id", track), ("sample_id", sample),
                           ("probability", probability), ("predicted_trajectory_x", mode[:, 0].tolist()),
                           ("predicted_trajectory_y", mode[:, 1].tolist())):
            rows[key].append(value)
pq.write_table(pa.table(rows), sys.argv[2])
print(f"{export.num_rows} samples x {len(MODES)} modes -> {sys.argv[2]}")
PY

# --- evaluations -----------------------------------------------------------------------------
step evaluate_ckpt ontrack evaluate model.ckpt --data "$SOURCE" --out eval/ckpt
step evaluate_attack ontrack evaluate model.ckpt --data "$SOURCE" --out eval/ckpt_attack \
    --attack smooth_turn:2,ripple_road:-1,double_turn:3
step_stdout evaluate_cv stdout/evaluate_cv.json \
    ontrack evaluate --predictions cv_predictions.parquet --data "$SOURCE" --out eval/cv --json

# --- reports ---------------------------------------------------------------------------------
step_stdout report_md stdout/report.txt \
    ontrack report eval/ckpt eval/ckpt_attack eval/cv --paper av2 --attack-detail kind \
    --out report/report.md
step report_csv ontrack report eval/ckpt eval/ckpt_attack eval/cv --baseline cv \
    --attack-detail power --out report/report.csv
step report_tex ontrack report eval/cv eval/ckpt_attack --resamples 500 --seed 7 \
    --out report/report.tex

# --- a tiny study: 3 rows x 2 seeds, with attack, curve and acceptance checks -----------------
cat >study.yaml <<'YAML'
# The snapshot's study: a baseline, + Offroad, and a fine-tuned + Offroad row compared with
# + Offroad; 2 training steps each (the tests' tiny_study.yaml, with attack and curve).
name: snapshot_study
title: Snapshot study
test_source: synthetic:6:4242
seeds: [0, 1]
attack: smooth_turn:2
curve: {aux: offroad}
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
  - {name: Tiny + Offroad, slug: tiny_offroad, overrides: [aux=offroad, aux.weights.alpha=0.05]}
  - name: Tiny + Offroad (ft)
    slug: tiny_offroad_ft
    overrides: [finetune.max_steps=1, aux=offroad, aux.weights.alpha=0.1]
    finetune_from: tiny
    baseline: tiny_offroad
checks:
  - {row: tiny_offroad, metric: offroad, change_at_most: 1000000}
  - {row: tiny_offroad_ft, metric: min_ade, change_at_least: 1000000}
YAML
step study ontrack study study.yaml --out study --jobs 1

# --- figures ---------------------------------------------------------------------------------
# (a predictions-file evaluation keeps no modes to draw: only the checkpoint's are plotted)
step plot_worst ontrack plot eval/ckpt eval/ckpt_attack --worst offroad --count 2 \
    --of ckpt_attack --out plots/worst_offroad.png
step plot_attack ontrack plot eval/ckpt_attack --worst direction --count 1 \
    --attack ripple_road:-1 --out plots/attacked.png
step plot_curve ontrack plot curve study/evaluations/* --out plots/curve.png

printf '%-22s %s s\n' total "$(seconds_since "$SNAPSHOT_START")"
echo "finished: $(date -Is); $(uptime)" >>logs/snapshot.txt
echo "snapshot written to $OUT"
