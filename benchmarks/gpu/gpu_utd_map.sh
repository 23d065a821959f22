#!/usr/bin/env bash
# One device call: cells of the updates-per-env-step map (issue 34), each one 5-seed vmapped run of
# scripts/train.py. Run from the repo root with .whl carried.
# Usage: DEADLINE_S=570 bash benchmarks/gpu/gpu_utd_map.sh ENV:ALGO:UTD[:EXTRA ARGS] ...
# UTD is one of 0.008 0.03 0.125 0.5; each names one combination of the loop's settings (below: only the updates
# per vector step change, at 128 envs and batch 1024), the same table as tqc_jax/experiments/utd.py.
# Every cell gets --max-minutes from what is left of DEADLINE_S (seconds since the script started), so the
# call returns inside its limit; a cell that starts with less than MIN_LEFT_S left is skipped and says so.
# What comes back: gpu.txt and utd_runs.tgz (each cell's log, summary.json, metrics; no checkpoints).
set -uo pipefail
t0=$(date +%s)
source benchmarks/gpu/gpu_setup.sh
DEADLINE_S=${DEADLINE_S:-570}; STEPS=${STEPS:-1000000}; SEEDS=${SEEDS:-5}; MIN_LEFT_S=${MIN_LEFT_S:-100}
R=/tmp/utd; mkdir -p "$R"
# The device's copy of the tree may hold another .git than the commit sent: REVISION (set by the caller) wins.
if [ -n "${REVISION:-}" ]; then echo "$REVISION" > "$R/REVISION"; else git rev-parse --short HEAD > "$R/REVISION" 2> /dev/null || echo unknown > "$R/REVISION"; fi
for cell in "$@"; do
  IFS=: read -r env algo utd extra <<< "$cell"
  case "$utd" in  # the table of tqc_jax/experiments/utd.py (TABLE), read against this one by tests/test_utd.py
    0.008) g=1 ;;
    0.03) g=4 ;;
    0.125) g=16 ;;
    0.5) g=64 ;;
    *) echo "unknown updates per env step '$utd' in '$cell' (one of 0.008 0.03 0.125 0.5)"; exit 2 ;;
  esac
  name="${env}_utd${utd}_${algo}"
  left=$(( DEADLINE_S - ($(date +%s) - t0) ))
  if [ "$left" -lt "$MIN_LEFT_S" ]; then echo "=== $name skipped: $left s left of $DEADLINE_S" | tee -a "$R/skipped.txt"; continue; fi
  mins=$(python3 -c "print(round(($left - 30) / 60, 2))")
  echo "=== $name: 128 envs, batch 1024, $g updates per vector step; --max-minutes $mins ($left s left)"
  # shellcheck disable=SC2086
  timeout "$left" python3 scripts/train.py --env "$env" --algo "$algo" --num-seeds "$SEEDS" --num-envs 128 \
    --loop.batch-size 1024 --loop.grad-updates-per-step "$g" --loop.eval-every 100000 --total-steps "$STEPS" \
    --max-minutes "$mins" --run-dir "$R/$name" --log.no-progress-bar --checkpoint.no-save-buffer $extra 2>&1 \
    | grep -v -i "warp" | grep -v '^{"train' > "$R/$name.log"
  echo "exit ${PIPESTATUS[0]}" >> "$R/$name.log"
  grep -E "startup|compiled|done|stopping|Error" "$R/$name.log"
done
cp "$OUT/gpu.txt" "$R/" 2> /dev/null
tar czf "$OUT/utd_runs.tgz" --exclude=checkpoints -C /tmp utd && ls -la "$OUT"
