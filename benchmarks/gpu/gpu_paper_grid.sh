#!/usr/bin/env bash
# One device call: the paper's TQC-vs-SAC grid on Brax MJX locomotion (issue: "The paper's claims on a GPU"),
# resumable across calls. Run from the repo root with .whl carried (bash ../shared/gpu/fetch-wheels.sh).
# Usage: bash benchmarks/gpu/gpu_paper_grid.sh MINUTES TASK[:STEPS] ...   e.g.  8 halfcheetah:5000000 hopper:3000000
# Per task: python -m tqc_jax.experiments.grid --env TASK --algos tqc sac --drop-per-critic D 0 --num-seeds 5,
# cells in main-first order (TQC with the preset's d, SAC, then TQC d=0), all tasks sharing MINUTES of wall-clock.
# A grid stopped by its budget keeps its finished cells and checkpoints the running one (agent and envs, no replay
# buffer: it resumes with an empty buffer, which the closing note of such a run must say). The grid comes back as
# grid.tgz (or grid.tgz.partNN, 15 MiB each; benchmarks/gpu/campaign.py pack): every cell without the checkpoints of
# finished cells, the stopped cell with its newest one (all checkpoints dropped, and said so, if that would not fit
# the 8 files / 64 MiB a call returns). To continue in a later call, here:
#   rm -rf .grid && mkdir .grid && cat FILES_AT/grid.tgz* | tar xz -C .grid --strip-components=1
# then carry .grid (git-ignored) with .whl and run the same command. (A 5-seed cell's checkpoint is ~21-38 MiB
# compressed, benchmarks/gpu/QUEUE.md: check with du -sh .grid .whl that the call stays within 64 MiB.)
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
MINUTES=$1; shift
T0=$(date +%s)
mkdir -p /tmp/grid
[ -d .grid ] && cp -r .grid/. /tmp/grid/
n=$#
for spec in "$@"; do
  IFS=: read -r task steps <<< "$spec"
  steps=${steps:-5000000}
  d=$(python3 -c "from tqc_jax.config.presets import preset; print(preset('$task').agent.drop_per_critic)")
  left=$(python3 -c "print(max(0.5, ($MINUTES * 60 - ($(date +%s) - $T0)) / 60 / $n))")
  n=$((n - 1))
  echo "=== $task: $steps env steps per seed, 5 seeds, d in {$d, 0} and SAC, up to $left min"
  timeout $(python3 -c "print(int($left * 60 + 120))") python3 -m tqc_jax.experiments.grid --env "$task" \
    --algos tqc sac --drop-per-critic "$d" 0 --num-seeds 5 --total-steps "$steps" --max-minutes "$left" \
    --no-checkpoint-buffer --out-dir "/tmp/grid/$task" 2>&1 | grep -v -i "warp" | tee -a "$OUT/grid.log" | tail -n 8
done
# results.json/md, figures, per-cell logs and policies, and the stopped cell's newest checkpoint (to continue).
python3 benchmarks/gpu/campaign.py pack /tmp/grid --name grid --keep-checkpoints --out "$OUT" && ls -la "$OUT"
echo "total: $(( $(date +%s) - T0 )) s"
