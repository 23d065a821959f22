#!/usr/bin/env bash
# One device call: TQC's truncation ablation on one Brax MJX task as ONE vmapped program (issue 28, items 1 and 3):
# d (atoms dropped per critic) in {0, 1, 2, 3, 5} x 5 seeds = 25 runs, `python -m tqc_jax.experiments.grid
# --vmap-values` (cells that differ only in hyperparameter values train as one program; each cell keeps its own
# run directory, metrics, summaries and policies). Run from the repo root with .whl carried.
# Usage: bash benchmarks/gpu/gpu_ablation.sh MINUTES TASK[:STEPS]      e.g.  7.5 walker2d:1500000
# The grid prints its GPU time estimate first (tqc_jax/experiments/rates.py). A program stopped by its budget
# checkpoints every cell (agent and envs, no replay buffer) and resumes them together in a later call; but five
# 5-seed checkpoints (~20 MiB each compressed) do not fit the 64 MiB a call carries, so choose STEPS for the group
# to finish inside its call (benchmarks/gpu/QUEUE.md, item h). The results come back as ablation.tgz
# (benchmarks/gpu/campaign.py pack): every cell without its checkpoints if finished.
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
MINUTES=$1; TASK_SPEC=$2
IFS=: read -r task steps <<< "$TASK_SPEC"
steps=${steps:-1500000}
T0=$(date +%s)
mkdir -p /tmp/ablation
[ -d .ablation ] && cp -r .ablation/. /tmp/ablation/
echo "=== $task: d in {0, 1, 2, 3, 5} x 5 seeds as one vmapped program, $steps env steps per run, up to $MINUTES min"
timeout $(python3 -c "print(int($MINUTES * 60 + 120))") python3 -m tqc_jax.experiments.grid --env "$task" \
  --algos tqc --drop-per-critic 0 1 2 3 5 --num-seeds 5 --vmap-values --total-steps "$steps" \
  --max-minutes "$MINUTES" --no-checkpoint-buffer --out-dir "/tmp/ablation/$task" 2>&1 | grep -v -i "warp" \
  | tee -a "$OUT/ablation.log" | tail -n 20
python3 benchmarks/gpu/campaign.py pack /tmp/ablation --name ablation --keep-checkpoints --out "$OUT" && ls -la "$OUT"
echo "total: $(( $(date +%s) - T0 )) s"
