#!/usr/bin/env bash
# One device call's share of the grid: trains the named units into $OUT/runs (resumable),
# stops before the call's time limit, and keeps only what the docs need (no checkpoints).
#   bash train/device_grid.sh SECONDS [reproduce_paper.py args...]
# Needs $OUT (the device tool's output folder) and the wheels' PYTHONPATH set by the caller.
set -u
budget=$1; shift
mkdir -p "$OUT/runs"
[ -d runs/paper ] && cp -r runs/paper/. "$OUT/runs/"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"
timeout --signal=INT "$budget" python3 train/reproduce_paper.py --runs-dir "$OUT/runs" \
  --out "$OUT/results" --skip-eval "$@" 2>&1 | tee -a "$OUT/grid_log.txt"
for unit in "$OUT"/runs/*/; do
  [ -f "$unit/done.json" ] && rm -rf "$unit/checkpoints"
done
du -sh "$OUT/runs"
