#!/usr/bin/env bash
# One device call: time to 0.95 eval success on FetchPush (benchmarks/time_to_solve.py), this checkout first,
# then the older commit unpacked in .oldrev, each at most ~4.5 min, so the two are measured on the same card in
# the same call. No persistent compilation cache for either (both compile from scratch, as a fresh machine does).
# Before the call, from the repo root:
#   bash ../shared/gpu/fetch-wheels.sh
#   mkdir -p .oldrev && git archive 36cc274 | tar -x -C .oldrev && echo 36cc274 > .oldrev/REVISION
# and carry .whl and .oldrev. Files back: gpu.txt, time_to_solve.json (both rows), new.log, old.log.
# Copy the rows into docs/results/gpu/time_to_solve.json (or pass --out there when run by hand).
# ENV_NAME, THRESHOLD and TRAIN_ARGS (train.py flags for both checkouts) change the task: for a CPU check only,
# e.g. GPU_SETUP_NO_INSTALL=1 ENV_NAME=inverted_pendulum THRESHOLD=0 TRAIN_ARGS="--total-steps 400" MIN=4 OUT=/tmp/x.
set -uo pipefail
T0=$(date +%s)  # the call's start: the wheel install counts against its 600 s
source benchmarks/gpu/gpu_setup.sh
MIN=${MIN:-4.4}
ENV_NAME=${ENV_NAME:-FetchPush}
THRESHOLD=${THRESHOLD:-0.95}
read -r -a TA <<< "${TRAIN_ARGS:-}"
TTS=$(mktemp -d /tmp/tts.XXXXXX)  # the two run dirs (fresh: a run dir that holds a run is refused)
timeout 290 python3 benchmarks/time_to_solve.py --env "$ENV_NAME" --threshold "$THRESHOLD" --max-minutes "$MIN" \
  --run-dir "$TTS/new" --out "$OUT/time_to_solve.json" -- "${TA[@]}" 2>&1 | grep -v -i warp | tee "$OUT/new.log" | tail -n 5
echo "after new: $(( $(date +%s) - T0 )) s"
if [ -f .oldrev/scripts/train.py ]; then
  # What is left of the call's 600 s (20 s kept for the transfer back), less the child's grace after SIGINT.
  left=$(( 580 - ($(date +%s) - T0) )); [ "$left" -gt 295 ] && left=295
  OLD_MIN=$(python3 -c "print(round(min($MIN, ($left - 25) / 60), 2))")
  echo "old code: up to $OLD_MIN min (${left} s left)"
  timeout "$left" python3 benchmarks/time_to_solve.py --env "$ENV_NAME" --threshold "$THRESHOLD" --max-minutes "$OLD_MIN" \
    --code .oldrev --grace-s 20 --run-dir "$TTS/old" --out "$OUT/time_to_solve.json" -- "${TA[@]}" 2>&1 \
    | grep -v -i warp | tee "$OUT/old.log" | tail -n 5
  grep -v -i warp "$TTS/old.train.log" | tail -n 30 >> "$OUT/old.log"
else
  echo ".oldrev/scripts/train.py missing: carry .oldrev (see the header of this script)" | tee "$OUT/old.log"
fi
echo "total: $(( $(date +%s) - T0 )) s"
