#!/usr/bin/env bash
# Learning benchmark: train TASK for each seed, checkpointing every K iterations, then
# evaluate every checkpoint (10 deterministic episodes, seeds 0..9) and report the first
# env step (and training wall seconds) at which the eval mean reaches THRESHOLD, plus the
# final eval. Usage: benches/solve.sh TASK THRESHOLD "SEEDS" [extra train flags...]
# Env: BIN (default target/release/gruppo), OUT (default runs/bench), EVERY (default 2),
# EVAL_ONLY=1 to re-score an existing run without training.
set -euo pipefail
task=$1 threshold=$2 seeds=$3; shift 3
BIN=${BIN:-target/release/gruppo}
OUT=${OUT:-runs/bench}
EVERY=${EVERY:-2}
mkdir -p "$OUT"
for seed in $seeds; do
  run="$OUT/$task-s$seed$(printf '%s' "$*" | tr -c 'a-z0-9' '_' | sed 's/^_*//;s/_*$//' | sed 's/^./-&/')"
  start=$(date +%s.%N)
  [ -n "${EVAL_ONLY:-}" ] || "$BIN" train --task "$task" --seed "$seed" -o "$run" --force --set checkpoint_every="$EVERY" --set keep_checkpoints=0 "$@" 2>"$run.train.log" || { echo "train failed: $run" >&2; exit 1; }
  train_wall=$(echo "$(date +%s.%N) - $start" | bc)
  first="" first_wall=""
  # Numeric order of the step in the folder name (the run path itself may contain "_").
  for ck in $(ls -d "$run"/checkpoints/step_* | awk -F/ '{print $NF" "$0}' | sort -t_ -k2 -n | cut -d" " -f2); do
    step=${ck##*_}
    mean=$("$BIN" eval --run "$run" --checkpoint "$ck" --episodes 10 --seed 0 --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["mean_return"])')
    if [ -z "$first" ] && python3 -c "import sys; sys.exit(0 if $mean >= $threshold else 1)"; then
      first=$step
      first_wall=$(python3 -c "import json; print(round(json.load(open('$ck/state.json'))['wall_s'], 1))")
    fi
    last=$mean
  done
  printf '{"task":"%s","seed":%s,"flags":"%s","threshold":%s,"first_step":%s,"first_wall_s":%s,"final_eval":%s,"train_wall_s":%.1f}\n' \
    "$task" "$seed" "$*" "$threshold" "${first:-null}" "${first_wall:-null}" "$last" "$train_wall"
done
