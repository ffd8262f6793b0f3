#!/bin/bash
# Part 1 of the ablation study (none / standard / naive / augundo, 3 seeds) at 128x416 and thousands
# of steps, on one GPU, within a wall-clock limit. Runs are resumable: a second call continues, and
# whatever finished is collected into OUT/results.csv, table.md and ablation.png (exit status 124
# when the limit stopped it, 0 when every run finished).
#   bash examples/ablation_gpu.sh [OUT]                # defaults below (one H100: 2000 steps, 6 runs at once)
#   STEPS=3000 LIMIT=1200 bash examples/ablation_gpu.sh
#   PY=python3 COPY_TO=/some/dir bash examples/ablation_gpu.sh   # no .venv there; copy the small result files
set -u
# paths given by the caller are theirs (relative to where they called from); the defaults are the repository's
[ -n "${1:-}" ] && OUT=$(realpath -m -- "$1") || OUT=runs/ablation-gpu
[ -n "${DATA:-}" ] && DATA=$(realpath -m -- "$DATA")
[ -n "${COPY_TO:-}" ] && COPY_TO=$(realpath -m -- "$COPY_TO")
cd "$(dirname "$0")/.."
if [ -z "${PY:-}" ]; then [ -x .venv/bin/python ] && PY=.venv/bin/python || PY=python3; fi
DATA=${DATA:-data/world128}
STEPS=${STEPS:-2000}
SIZE=${SIZE:-128x416}
FRAMES=${FRAMES:-150}
SEEDS=${SEEDS:-3}
JOBS=${JOBS:-6}              # trainings at once on the one GPU (each is small)
THREADS=${THREADS:-12}       # CPU threads split between them (data loading, augundo on the host)
DEVICE=${DEVICE:-cuda}
LIMIT=${LIMIT:-540}          # seconds for the trainings; the collect runs after it
COPY_TO=${COPY_TO:-}         # if set: results.csv, table.md and ablation.png are copied there at the end
export AUGUNDO_FSYNC=${AUGUNDO_FSYNC:-0}  # no fsync per checkpoint: a scratch GPU machine, not a power-cut-safe disk
[ -d "$DATA" ] || "$PY" -m integrations.sc_depth synth --out "$DATA" --sequences 3 --frames "$FRAMES" \
    --size "$SIZE" --seed 3 --no-progress
timeout "$LIMIT" "$PY" -m integrations.sc_depth ablate --data "$DATA" --out "$OUT" --preset kitti-mono \
    --codes none --baselines standard,naive,none --seeds "$SEEDS" --jobs "$JOBS" --threads "$THREADS" \
    --steps "$STEPS" --size "$SIZE" --batch-size 4 --train-sequences seq_00 --val-every 250 \
    --checkpoint-every 250 --device "$DEVICE" --workers 1
status=$?
echo "ablate exit status $status (124: stopped at the ${LIMIT}s limit; rerun to continue)"
"$PY" -m integrations.sc_depth ablate --collect "$OUT" || exit
cat "$OUT/table.md"
if [ -n "$COPY_TO" ]; then mkdir -p "$COPY_TO" && cp "$OUT/results.csv" "$OUT/table.md" "$OUT/ablation.png" "$COPY_TO/"; fi
exit "$status"  # 0 when every run finished, 124 at the time limit (the table then has what finished)
