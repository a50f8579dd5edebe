#!/usr/bin/env bash
# CPU-sized training settings side by side on a many-core host: each named setting trains
# the normal wrench on JAX's CPU backend pinned to its own 2 cores (the size of the
# project's CPU machine), for SECONDS of training each, all at once.
#   bash .ci/gpu/cpu_sweep.sh SECONDS NAME "FLAGS" [NAME "FLAGS" ...]
# Writes $OUT/sweep/NAME/{metrics.jsonl,log.txt,final_eval.json} and $OUT/sweep/cpu.txt.
# Needs $OUT and the wheels' PYTHONPATH set by the caller.
set -u
seconds=$1; shift
mkdir -p "$OUT/sweep"
lscpu | grep -E "Model name|^CPU\(s\)" > "$OUT/sweep/cpu.txt"
core=0
pids=()
while [ $# -ge 2 ]; do
  name=$1; flags=$2; shift 2
  dir=/tmp/sweep/$name
  rm -rf "$dir"; mkdir -p "$OUT/sweep/$name"
  # shellcheck disable=SC2086
  JAX_PLATFORMS=cpu CUDA_VISIBLE_DEVICES="" taskset -c "$core,$((core + 1))" \
    timeout --signal=INT $((seconds + 150)) python3 -m mjx_toolgym.train \
    --run-dir "$dir" --time-limit-s "$seconds" $flags > "$OUT/sweep/$name/log.txt" 2>&1 &
  pids+=($!)
  core=$((core + 2))
done
for pid in "${pids[@]}"; do wait "$pid"; done
for dir in /tmp/sweep/*/; do
  name=$(basename "$dir")
  cp "$dir"/metrics.jsonl "$dir"/final_eval.json "$OUT/sweep/$name/" 2>/dev/null
done
