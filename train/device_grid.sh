#!/usr/bin/env bash
# One device call's share of the grid: trains the named units into $OUT/runs (resumable),
# stops before the call's time limit, and keeps only what the docs need (no checkpoints of
# finished units).
#   bash train/device_grid.sh SECONDS [reproduce_paper.py args...] [:: more args...]
# Each `::`-separated group of arguments is a lane: lanes run as separate processes on the
# same GPU at once, each with an even share of its memory, so that one lane's XLA compile
# (CPU-bound, tens of seconds per unit) overlaps the other's training. Units already in
# runs/paper (carried from an earlier call) are resumed, not retrained.
# Needs $OUT (the device tool's output folder) and the wheels' PYTHONPATH set by the caller.
set -u
budget=$1; shift
mkdir -p "$OUT/runs"
[ -d runs/paper ] && cp -r runs/paper/. "$OUT/runs/"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"

lanes=()
current=""
for arg in "$@"; do
  if [ "$arg" = "::" ]; then lanes+=("$current"); current=""; else current+=" $(printf '%q' "$arg")"; fi
done
lanes+=("$current")
fraction=$(python3 -c "print(round(0.9 / ${#lanes[@]}, 2))")

pids=()
for i in "${!lanes[@]}"; do
  eval "lane_args=(${lanes[$i]})"
  echo "lane $i: ${lane_args[*]} (memory fraction $fraction)" | tee -a "$OUT/grid_log_$i.txt"
  XLA_PYTHON_CLIENT_MEM_FRACTION=$fraction timeout --signal=INT "$budget" \
    python3 train/reproduce_paper.py --runs-dir "$OUT/runs" --out "$OUT/results_$i" \
    --skip-eval "${lane_args[@]}" >> "$OUT/grid_log_$i.txt" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
for unit in "$OUT"/runs/*/; do
  [ -f "$unit/done.json" ] && rm -rf "$unit/checkpoints"
done
tail -n 5 "$OUT"/grid_log_*.txt
du -sh "$OUT/runs"
