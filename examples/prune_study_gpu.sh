#!/usr/bin/env bash
# The pruning study (examples/prune_study.py) at 128x416 with thousands of steps, on one GPU, within ~10 minutes.
#
#   examples/prune_study_gpu.sh [OUT]          (default OUT: runs/prune_study_gpu)
#
# Scale: three seeds (the table needs a mean and a spread), AugUndo on and off; per setting a
# 1000-step dense run, then from it dense-continued / irregular / filter / pattern, each 250 ADMM +
# 250 fine-tuning steps (18,000 training steps in all, batch 4), 4 jobs sharing the GPU. Not yet
# run on a GPU (none in this project's sessions so far; a CPU smoke run at a tiny scale is a slow
# test in tests/test_examples.py): time it once and adjust DENSE/ADMM/FT (or SEEDS=0 for a first
# timing) if the GPU is slower.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/prune_study_gpu}
PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/world128}
DENSE=${DENSE:-1000}
ADMM=${ADMM:-250}
FT=${FT:-250}
SEEDS=${SEEDS:-0,1,2}
SIZE=${SIZE:-128x416}
FRAMES=${FRAMES:-150}
DEVICE=${DEVICE:-cuda}      # DEVICE=cpu with tiny DENSE/ADMM/FT/SIZE/FRAMES: a smoke test of this script (tests/test_examples.py)
JOBS=${JOBS:-4}
VAL_EVERY=${VAL_EVERY:-500}
CKPT_EVERY=${CKPT_EVERY:-250}
VO_LENGTHS=${VO_LENGTHS:-10,20,40,60,80}
if [ ! -f "$DATA/world.json" ]; then  # the CPU study's world (data/world64 from `synth ... --seed 3`: 3 sequences of 150 frames), at 128x416
  "$PY" -m integrations.world --out "$DATA" --sequences 3 --frames "$FRAMES" --seed 3 --moving-objects 2 --size "$SIZE" --no-progress
fi
exec "$PY" examples/prune_study.py --data "$DATA" --out "$OUT" --device "$DEVICE" --size "$SIZE" --batch-size 4 \
  --seeds "$SEEDS" --dense-steps "$DENSE" --admm-steps "$ADMM" --finetune-steps "$FT" \
  --val-every "$VAL_EVERY" --checkpoint-every "$CKPT_EVERY" --jobs "$JOBS" --threads 2 --vo-lengths "$VO_LENGTHS"
