#!/usr/bin/env bash
# One device call's share of the grid: trains the named units into $GRID_RUNS (resumable),
# stops before the call's time limit, and keeps only what the docs need (no checkpoints of
# finished units).
#   bash train/device_grid.sh SECONDS [reproduce_paper.py args...] [:: more args...]
# Each `::`-separated group of arguments is a lane: lanes run as separate processes on the
# same GPU at once, each with an even share of its memory, so that one lane's XLA compile
# (CPU-bound, tens of seconds per unit) overlaps the others' training. Lanes must name
# disjoint units (two lanes on one unit would write the same folder). Units already in
# runs/paper (carried from an earlier call) are resumed, not retrained.
# The runs live in $GRID_RUNS (default /tmp/grid_runs), outside $OUT, so that an unfinished
# unit's checkpoints stay on a warm machine for the next call; what comes back is one archive,
# $OUT/runs.tgz, of everything but the checkpoints (the device returns no deep folders).
# The lanes' logs and summaries go into a second archive, $OUT/logs.tgz: the device returns
# only a few files per call, and eight lanes' loose logs once crowded runs.tgz out.
# Unpack them here with `mkdir -p runs/paper && tar xzf runs.tgz -C runs/paper` and
# `tar xzf logs.tgz -C SOMEWHERE`.
# Needs $OUT (the device tool's output folder) and the wheels' PYTHONPATH set by the caller.
set -u
budget=$1; shift
runs=${GRID_RUNS:-/tmp/grid_runs}
mkdir -p "$runs"
[ -d runs/paper ] && cp -rn runs/paper/. "$runs/"
logs=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$logs/gpu.txt" 2>&1
date -u > "$logs/dates.txt"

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
  echo "lane $i: ${lane_args[*]} (memory fraction $fraction)" | tee -a "$logs/grid_log_$i.txt"
  XLA_PYTHON_CLIENT_MEM_FRACTION=$fraction timeout --signal=INT "$budget" \
    python3 train/reproduce_paper.py --runs-dir "$runs" --out "$logs/results_$i" \
    --skip-eval "${lane_args[@]}" >> "$logs/grid_log_$i.txt" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
date -u >> "$logs/dates.txt"
tar czf "$OUT/runs.tgz" --exclude=checkpoints -C "$runs" .
tar czf "$OUT/logs.tgz" -C "$logs" .
tail -n 3 "$logs"/grid_log_*.txt
ls "$runs"/*/done.json
du -sh "$OUT/runs.tgz"
