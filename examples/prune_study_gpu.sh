#!/usr/bin/env bash
# The pruning study (examples/prune_study.py) at 128x416 with thousands of steps, on one GPU, within ~10 minutes.
#
#   examples/prune_study_gpu.sh [OUT]          (default OUT: runs/prune_study_gpu)
#   PY=python3 COPY_TO=/some/dir examples/prune_study_gpu.sh   # no .venv there; copy the small result files
#
# Scale: three seeds (the table needs a mean and a spread), AugUndo on and off; per setting an
# 800-step dense run, then from it dense-continued / irregular / filter / pattern, each 200 ADMM +
# 200 fine-tuning steps (a Z/U update every 100; 14,400 training steps in all, batch 4), 4 jobs sharing the GPU, the dense
# runs first. LIMIT (default 500 s) stops whatever is still running then and writes the table of
# the finished runs (exit status 3; a rerun resumes the rest from their checkpoints), so the
# script ends within about 10 minutes whatever the GPU's speed. Not yet run on a GPU (none in this
# project's sessions so far; a CPU smoke run at a tiny scale is a slow test in
# tests/test_examples.py): time it once and adjust DENSE/ADMM/FT (or SEEDS=0 for a first timing).
set -euo pipefail
# paths given by the caller are theirs (relative to where they called from); the defaults are the repository's
[ -n "${1:-}" ] && OUT=$(realpath -m -- "$1") || OUT=runs/prune_study_gpu
[ -n "${DATA:-}" ] && DATA=$(realpath -m -- "$DATA")
[ -n "${COPY_TO:-}" ] && COPY_TO=$(realpath -m -- "$COPY_TO")
cd "$(dirname "$0")/.."
if [ -z "${PY:-}" ]; then [ -x .venv/bin/python ] && PY=.venv/bin/python || PY=python3; fi
DATA=${DATA:-data/world128}
DENSE=${DENSE:-800}
ADMM=${ADMM:-200}
FT=${FT:-200}
ADMM_EVERY=${ADMM_EVERY:-100}  # Z/U updates 100 steps apart: at lr 1e-4 a shorter W-step leaves the gap rising (docs/pruning.md)
SEEDS=${SEEDS:-0,1,2}
SIZE=${SIZE:-128x416}
FRAMES=${FRAMES:-150}
DEVICE=${DEVICE:-cuda}      # DEVICE=cpu with tiny DENSE/ADMM/FT/SIZE/FRAMES: a smoke test of this script (tests/test_examples.py)
JOBS=${JOBS:-4}
VAL_EVERY=${VAL_EVERY:-500}
CKPT_EVERY=${CKPT_EVERY:-250}
VO_LENGTHS=${VO_LENGTHS:-10,20,40,60,80}
LIMIT=${LIMIT:-500}         # seconds for the jobs (0: no limit)
COPY_TO=${COPY_TO:-}        # if set: results.csv and table.md are copied there at the end
export AUGUNDO_FSYNC=${AUGUNDO_FSYNC:-0}  # no fsync per checkpoint: a scratch GPU machine, not a power-cut-safe disk
if [ ! -f "$DATA/world.json" ]; then  # the CPU study's world (data/world64 from `synth ... --seed 3`: 3 sequences of 150 frames), at 128x416
  "$PY" -m integrations.world --out "$DATA" --sequences 3 --frames "$FRAMES" --seed 3 --moving-objects 2 --size "$SIZE" --no-progress
fi
status=0
"$PY" examples/prune_study.py --data "$DATA" --out "$OUT" --device "$DEVICE" --size "$SIZE" --batch-size 4 \
  --seeds "$SEEDS" --dense-steps "$DENSE" --admm-steps "$ADMM" --finetune-steps "$FT" --admm-every "$ADMM_EVERY" \
  --val-every "$VAL_EVERY" --checkpoint-every "$CKPT_EVERY" --jobs "$JOBS" --threads 2 --vo-lengths "$VO_LENGTHS" \
  --time-limit "$LIMIT" || status=$?
if [ -n "$COPY_TO" ] && [ -f "$OUT/table.md" ]; then mkdir -p "$COPY_TO" && cp "$OUT/results.csv" "$OUT/table.md" "$COPY_TO/"; fi
exit "$status"
