#!/usr/bin/env bash
# One device call (issue 34, item 2): are cheaper MJX solver options (`--physics playground|cheap`,
# envs/locomotion.py, docs/ENV_LOCOMOTION.md) worth making the default of hopper, walker2d and halfcheetah? Both must
# hold: env steps/s >= 3x the default's, and policies trained with them keep >= 0.95 of their return under the
# default options. Run from the repo root with .whl carried; PARTS picks what the call measures:
#   PARTS=speed (the default; ~6.5 min)  (a) benchmarks/physics_speed.py: env steps/s of every ENVS x PHYSICS program
#       in one process, side by side: the raw env step through envs.VectorEnv (auto-reset) at NUM_ENVS envs x SEEDS
#       seeds vmapped, random actions, STEPS vector steps per timed call, warm-up excluded, the median of REPEATS
#       repeats taken round each env's programs in turn; with each program's random-policy statistics. One env at a
#       time, its files rewritten after each: on the H200 of 2026-12-25 every program took 42-68 s to compile and
#       warm up, and the call that compiled all nine (3 envs x 3 options) first was stopped at 350 s before it timed
#       any. So PHYSICS defaults to "default cheap" (6 programs); PHYSICS=playground is a call of its own.
#   PARTS=transfer (~9.5 min)            (b) TRANSFER_TASK trained with --physics CHEAP, TRANSFER_SEEDS seeds vmapped,
#       TRAIN_ARGS (default: --utd 0.125's sizes, 128 envs, batch 1024, 16 updates per vector step, 1M env steps),
#       its --max-minutes from what is left of DEADLINE_S less EVAL_S; then benchmarks/physics_transfer.py evaluates
#       each seed's policy for EPISODES episodes under CHEAP and under default (the same keys in both).
# Usage: bash benchmarks/gpu/gpu_cheap_physics.sh; PARTS=transfer bash benchmarks/gpu/gpu_cheap_physics.sh
#        (TRANSFER_TASK=walker2d, CHEAP=playground, ... for the other tasks and options).
# Files back (at most 7): gpu.txt, physics_speed.{json,md,log}; transfer.{json,md}, transfer_run.tgz (the run without
# checkpoints: logs, metrics, summaries, policies; train.log and transfer.log).
# CPU check (benchmarks/gpu/QUEUE.md, "CPU checks"): GPU_SETUP_NO_INSTALL=1 OUT=/tmp/x PARTS="speed transfer" ENVS=hopper \
#   PHYSICS="default cheap" NUM_ENVS=4 SEEDS=2 STEPS=20 REPEATS=2 TRANSFER_SEEDS=2 EPISODES=2 DEADLINE_S=3600 \
#   EVAL_S=1500 TRAIN_ARGS="--num-envs 4 --total-steps 80 --loop.steps-per-chunk 10 --loop.eval-every 40 \
#   --loop.num-eval-envs 2 --loop.learning-starts 40 --loop.batch-size 16 --loop.grad-updates-per-step 1 \
#   --agent.actor-hidden 8 --agent.critic-hidden 8 --agent.n-quantiles 10" bash benchmarks/gpu/gpu_cheap_physics.sh
set -uo pipefail
T0=$(date +%s)
source benchmarks/gpu/gpu_setup.sh
DEADLINE_S=${DEADLINE_S:-570}; PARTS=${PARTS:-speed}
ENVS=${ENVS:-"hopper walker2d halfcheetah"}; PHYSICS=${PHYSICS:-"default cheap"}
NUM_ENVS=${NUM_ENVS:-128}; SEEDS=${SEEDS:-5}; STEPS=${STEPS:-200}; REPEATS=${REPEATS:-3}
TRANSFER_TASK=${TRANSFER_TASK:-hopper}; CHEAP=${CHEAP:-cheap}; TRANSFER_SEEDS=${TRANSFER_SEEDS:-3}
EPISODES=${EPISODES:-100}; EVAL_S=${EVAL_S:-150}; MIN_TRAIN_S=${MIN_TRAIN_S:-180}
TRAIN_ARGS=${TRAIN_ARGS:-"--num-envs 128 --loop.batch-size 1024 --loop.grad-updates-per-step 16 --loop.eval-every 100000 --total-steps 1000000"}
left() { echo $(( DEADLINE_S - ($(date +%s) - T0) )); }
for part in $PARTS; do
  case "$part" in speed|transfer) ;; *) echo "unknown part '$part' in PARTS (speed, transfer)"; exit 2 ;; esac
done
git rev-parse --short HEAD 2> /dev/null || echo "${REVISION:-unknown revision}"
if [[ " $PARTS " == *" speed "* ]]; then
  echo "=== (a) env steps/s: {$ENVS} x {$PHYSICS}, $NUM_ENVS envs x $SEEDS seeds, $STEPS steps per call, $REPEATS repeats"
  # shellcheck disable=SC2086
  timeout "$(left)" python3 benchmarks/physics_speed.py --envs $ENVS --physics $PHYSICS --num-envs "$NUM_ENVS" \
    --seeds "$SEEDS" --steps "$STEPS" --repeats "$REPEATS" --out "$OUT/physics_speed.json" 2>&1 | grep -v -i warp \
    > "$OUT/physics_speed.log"
  echo "exit ${PIPESTATUS[0]}" >> "$OUT/physics_speed.log"
  tail -n 16 "$OUT/physics_speed.log"
fi
if [[ " $PARTS " == *" transfer "* ]]; then
  R=/tmp/cheap_physics; rm -rf "$R"; mkdir -p "$R"; run="$R/${TRANSFER_TASK}_${CHEAP}"
  budget=$(( $(left) - EVAL_S ))
  if [ "$budget" -lt "$MIN_TRAIN_S" ]; then
    echo "=== (b) not started: $budget s left for training (MIN_TRAIN_S=$MIN_TRAIN_S; EVAL_S=$EVAL_S kept for the evaluation)"
  else
    mins=$(python3 -c "print(round(($budget - 60) / 60, 2))")  # 60 s: the run's startup before its clock, and its exit
    echo "=== (b) $TRANSFER_TASK trained with --physics $CHEAP, $TRANSFER_SEEDS seeds, $TRAIN_ARGS, --max-minutes $mins"
    # shellcheck disable=SC2086
    timeout "$budget" python3 scripts/train.py --env "$TRANSFER_TASK" --physics "$CHEAP" --num-seeds "$TRANSFER_SEEDS" \
      $TRAIN_ARGS --max-minutes "$mins" --run-dir "$run" --log.no-progress-bar --checkpoint.no-save-buffer 2>&1 \
      | grep -v -i warp | grep -v '^{"train' > "$R/train.log"
    echo "exit ${PIPESTATUS[0]}" >> "$R/train.log"
    grep -E "startup|compiled|done|stopping|rror|exit" "$R/train.log"
    echo "=== (b) each seed's policy, $EPISODES episodes under --physics $CHEAP and default"
    timeout "$(left)" python3 benchmarks/physics_transfer.py "$run" --physics default --episodes "$EPISODES" \
      --out "$OUT/transfer.json" 2>&1 | grep -v -i warp > "$R/transfer.log"
    echo "exit ${PIPESTATUS[0]}" >> "$R/transfer.log"
    tail -n 12 "$R/transfer.log"
    tar czf "$OUT/transfer_run.tgz" --exclude=checkpoints -C /tmp cheap_physics
  fi
fi
ls -la "$OUT"
echo "total: $(( $(date +%s) - T0 )) s"
