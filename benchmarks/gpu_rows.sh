#!/usr/bin/env bash
# The CUDA rows of the benchmarks, one script after another, each within its own time limit (about
# 6 minutes in all on one GPU); each script's output goes to DIR/<name>.txt and its tail to stdout.
#
#   bash benchmarks/gpu_rows.sh DIR                 # on a machine with a CUDA GPU
#   PY=python3 bash benchmarks/gpu_rows.sh DIR      # where there is no .venv (kornia missing: its column is left out)
#   ALLOW_CPU=1 DEVICE=cpu SMALL=1 bash benchmarks/gpu_rows.sh DIR   # a smoke run of this script on a CPU
#
# augment.py times the CPU rows too and adds the CUDA rows by itself; prune_speed.py times the CUDA
# tables alone (--devices cuda);
# train_step.py times the SC-Depth step on DEVICE at 128x416 and 256x832 (the release's size).
set -u
DIR=$(realpath -m -- "${1:?usage: bash benchmarks/gpu_rows.sh DIR}")  # relative to where it is called from
cd "$(dirname "$0")/.."
if [ -z "${PY:-}" ]; then [ -x .venv/bin/python ] && PY=.venv/bin/python || PY=python3; fi
DEVICE=${DEVICE:-cuda}
REPEATS=${REPEATS:-20}
mkdir -p "$DIR"
if [ -z "${ALLOW_CPU:-}" ]; then
  "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 'gpu_rows.sh: no CUDA device (ALLOW_CPU=1 runs it anyway)')" || exit
fi
nvidia-smi > "$DIR/nvidia-smi.txt" 2>&1 || true
"$PY" -c "import torch; print(torch.__version__, torch.cuda.get_device_name() if torch.cuda.is_available() else 'no CUDA')" \
  > "$DIR/torch.txt" 2>&1
status=0
run() {  # NAME SECONDS ARGS...: one benchmark within SECONDS
  local name=$1 limit=$2 code
  shift 2
  echo "== $name ($*)"
  timeout "$limit" "$PY" "$@" > "$DIR/$name.txt" 2>&1
  code=$?
  echo "exit status $code" >> "$DIR/$name.txt"
  tail -n 30 "$DIR/$name.txt"
  [ "$code" -eq 0 ] || status=1
}
if [ -n "${SMALL:-}" ]; then  # the smoke run: the smallest inputs each script takes
  run augment 300 benchmarks/augment.py --repeats 1 --batch 2 --size 32x64 --allocator keep
  run prune_speed 300 benchmarks/prune_speed.py --size 64x96 --repeats 1
  run train_step 300 benchmarks/train_step.py --device "$DEVICE" --size 64x96 --batch-size 1 --repeats 1
else
  run augment 150 benchmarks/augment.py --repeats "$REPEATS" --allocator keep
  # the CUDA tables alone: the CPU table there would be multi-threaded (BENCHMARKS.md's are 1 thread)
  # and, at 256x832, could use up the time limit before the CUDA rows
  run prune_speed_128x416 60 benchmarks/prune_speed.py --size 128x416 --repeats "$REPEATS" --devices cuda
  run prune_speed_256x832 60 benchmarks/prune_speed.py --size 256x832 --repeats "$REPEATS" --devices cuda
  run train_step_128x416 60 benchmarks/train_step.py --device "$DEVICE" --size 128x416 --repeats 10
  run train_step_256x832 60 benchmarks/train_step.py --device "$DEVICE" --size 256x832 --repeats 10
fi
exit "$status"
