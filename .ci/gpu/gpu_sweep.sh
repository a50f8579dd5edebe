#!/usr/bin/env bash
# Training settings side by side on one GPU: each named setting trains with
# `python -m mjx_toolgym.train` in a process of its own, all at once, each with an even share
# of the GPU's memory, for at most SECONDS of training. Used to compare small settings by
# their curves against env steps and gradient steps (what a run costs on another machine),
# not by their wall time here.
#   bash .ci/gpu/gpu_sweep.sh SECONDS NAME "FLAGS" [NAME "FLAGS" ...]
# Writes $OUT/sweep.tgz holding NAME/{metrics.jsonl,log.txt,final_eval.json,config.json}.
# Needs $OUT and the wheels' PYTHONPATH set by the caller.
set -u
seconds=$1; shift
root=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$root/gpu.txt" 2>&1
fraction=$(python3 -c "print(round(0.9 / ($# / 2), 2))")
pids=()
while [ $# -ge 2 ]; do
  name=$1; flags=$2; shift 2
  mkdir -p "$root/$name"
  # shellcheck disable=SC2086
  XLA_PYTHON_CLIENT_MEM_FRACTION=$fraction timeout --signal=INT $((seconds + 120)) \
    python3 -m mjx_toolgym.train --run-dir "/tmp/gpu_sweep/$name" --time-limit-s "$seconds" \
    $flags > "$root/$name/log.txt" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
for dir in /tmp/gpu_sweep/*/; do
  name=$(basename "$dir")
  cp "$dir"/metrics.jsonl "$dir"/final_eval.json "$dir"/config.json "$root/$name/" 2>/dev/null
done
tail -n 2 "$root"/*/log.txt
tar czf "$OUT/sweep.tgz" -C "$root" .
