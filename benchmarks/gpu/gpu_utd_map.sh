#!/usr/bin/env bash
# One device call: cells of the updates-per-env-step map (issue 34), each one 5-seed vmapped run of
# scripts/train.py. Run from the repo root with .whl carried.
# Usage: DEADLINE_S=570 bash benchmarks/gpu/gpu_utd_map.sh ENV:ALGO:UTD[:EXTRA ARGS] ...
# UTD is one of 0.008 0.03 0.125 0.5; each names one combination of the loop's settings (below: only the updates
# per vector step change, at 128 envs and batch 1024), the same table as tqc_jax/experiments/utd.py. UTD `preset`
# is the task's own preset (its envs, batch and updates), the cell named by the preset's updates per env step
# (ant: 8 / 1024 = utd0.0078), so that benchmarks/utd_map.py puts it beside the map's rates (issue 34 item 4).
# CELL_S caps every cell's seconds (default: all that is left), so that cells of one call compare at equal
# wall-clock: e.g. CELL_S=270 STEPS=5000000 ... ant:tqc:preset ant:tqc:0.125.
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
    preset) g=preset ;;
    *) echo "unknown updates per env step '$utd' in '$cell' (one of 0.008 0.03 0.125 0.5 preset)"; exit 2 ;;
  esac
  if [ "$g" = preset ]; then
    rate=$(python3 -c "from tqc_jax.config.presets import preset; l = preset('$env').loop; print(f'{l.grad_updates_per_step / l.num_envs:.2g}')") || exit 2
    case " 0.008 0.03 0.125 0.5 " in *" $rate "*)
      echo "$env's preset has $rate updates per env step, the name of a table rate with other settings: not run (its cell would be read as that rate)"; exit 2 ;;
    esac
    name="${env}_utd${rate}_${algo}"; loop_args="--loop.eval-every 100000"  # the map's evaluation cadence
  else
    name="${env}_utd${utd}_${algo}"
    loop_args="--num-envs 128 --loop.batch-size 1024 --loop.grad-updates-per-step $g --loop.eval-every 100000"
  fi
  left=$(( DEADLINE_S - ($(date +%s) - t0) ))
  if [ -n "${CELL_S:-}" ] && [ "$left" -gt "$CELL_S" ]; then left=$CELL_S; fi
  if [ "$left" -lt "$MIN_LEFT_S" ]; then echo "=== $name skipped: $left s left of $DEADLINE_S" | tee -a "$R/skipped.txt"; continue; fi
  mins=$(python3 -c "print(round(($left - 30) / 60, 2))")
  what="$g updates per vector step"; [ "$g" = preset ] && what="the preset's envs, batch and updates"
  echo "=== $name: $what, $loop_args; --max-minutes $mins ($left s for it)"
  # shellcheck disable=SC2086
  timeout "$left" python3 scripts/train.py --env "$env" --algo "$algo" --num-seeds "$SEEDS" $loop_args \
    --total-steps "$STEPS" --max-minutes "$mins" --run-dir "$R/$name" --log.no-progress-bar --checkpoint.no-save-buffer $extra 2>&1 \
    | grep -v -i "warp" | grep -v '^{"train' > "$R/$name.log"
  echo "exit ${PIPESTATUS[0]}" >> "$R/$name.log"
  grep -E "startup|compiled|done|stopping|Error" "$R/$name.log"
done
cp "$OUT/gpu.txt" "$R/" 2> /dev/null
tar czf "$OUT/utd_runs.tgz" --exclude=checkpoints -C /tmp utd && ls -la "$OUT"
