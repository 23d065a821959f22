#!/usr/bin/env bash
# One device call (issue 29, items 3 and 4): FetchPush time to 0.95 eval success from process start for a list of
# settings, each in a fresh process (benchmarks/time_to_solve.py: cold, no persistent compilation cache, so the
# startup, the compile and the env constants are paid by every run as on a fresh machine), one after the other.
# SETTINGS: train.py config flags per run, runs separated by "|" (default: the preset, then G 16 and G 32, as many
# as fit); CAP_MIN: each run's cap in minutes, counted from its process start (default 3.6); a run is started
# only while at least MIN_LEFT_S (default 150) of the call's 580 s are left, its cap cut to what is left.
# The sweep of issue 29 over several calls (each ~9.7 min of device time; ~2 runs per call at ~220 s each):
#   SETTINGS="--loop.grad-updates-per-step 16|--loop.grad-updates-per-step 32"
#   SETTINGS="--loop.grad-updates-per-step 64|--loop.grad-updates-per-step 32 --loop.batch-size 16384"
#   SETTINGS="--num-envs 1024 --loop.grad-updates-per-step 16|--num-envs 4096 --loop.grad-updates-per-step 32"
#   SETTINGS="--num-envs 512 --loop.grad-updates-per-step 8|--loop.eval-every 250000"
# Prints the table after every run (settings, reached, env steps and seconds to the threshold, startup / compile /
# training seconds, final success, card, date, commit). Files back: gpu.txt, sweep_tts.json (every run's row),
# sweep_tts.md (the table), sweep_tts.log. ENV_NAME and THRESHOLD change the task; for a CPU check only:
#   GPU_SETUP_NO_INSTALL=1 ENV_NAME=inverted_pendulum THRESHOLD=-1e9 CAP_MIN=3 MIN_LEFT_S=60 OUT=/tmp/x \
#   SETTINGS="--num-envs 8 --total-steps 160 --loop.steps-per-chunk 10 --loop.eval-every 80 --loop.num-eval-envs 8 --loop.learning-starts 40 --loop.batch-size 32|--num-envs 8 --total-steps 160 --loop.steps-per-chunk 10 --loop.eval-every 80 --loop.num-eval-envs 8 --loop.learning-starts 40 --loop.batch-size 32 --loop.grad-updates-per-step 2"
set -uo pipefail
T0=$(date +%s)
source benchmarks/gpu/gpu_setup.sh
ENV_NAME=${ENV_NAME:-FetchPush}
THRESHOLD=${THRESHOLD:-0.95}
CAP_MIN=${CAP_MIN:-3.6}
MIN_LEFT_S=${MIN_LEFT_S:-150}
SETTINGS=${SETTINGS:-"|--loop.grad-updates-per-step 16|--loop.grad-updates-per-step 32"}
IFS='|' read -r -a RUNS <<< "$SETTINGS"
[ "${SETTINGS: -1}" = "|" ] && RUNS+=("")
SW=$(mktemp -d /tmp/sweep.XXXXXX)
i=0
for s in "${RUNS[@]}"; do
  i=$((i + 1))
  left=$(( 580 - ($(date +%s) - T0) ))
  if [ "$left" -lt "$MIN_LEFT_S" ]; then
    echo "=== run $i [${s:-preset}]: not started, ${left} s left (MIN_LEFT_S=$MIN_LEFT_S)" | tee -a "$OUT/sweep_tts.log"; continue
  fi
  M=$(python3 -c "print(round(min($CAP_MIN, ($left - 25) / 60), 2))")
  read -r -a TA <<< "$s"
  echo "=== run $i [${s:-preset}]: --max-minutes $M (${left} s left)" | tee -a "$OUT/sweep_tts.log"
  timeout "$left" python3 benchmarks/time_to_solve.py --env "$ENV_NAME" --threshold="$THRESHOLD" --max-minutes "$M" \
    --run-dir "$SW/run$i" --out "$OUT/sweep_tts.json" -- "${TA[@]}" 2>&1 | grep -v -i warp | grep -v '^{"train' \
    | tee -a "$OUT/sweep_tts.log" | tail -n 4
  [ -f "$OUT/sweep_tts.json" ] && python3 benchmarks/time_to_solve.py --table "$OUT/sweep_tts.json" | tee "$OUT/sweep_tts.md"
done
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/sweep_tts.log"
