#!/usr/bin/env bash
# One device call: the preset sweep (benchmarks/sweep_presets.py) on FetchPush and FetchPickAndPlace at
# 2048 envs, batch 4096 and G = 2, 8, 32 updates per vector step (UTD 4, 16, 64). Run from the repo root with
# .whl carried (bash ../shared/gpu/fetch-wheels.sh). Phase 1 compiles the six points' chunks and evaluations in
# six parallel processes into a persistent XLA cache (~3-4 min); phase 2 runs each point alone for ~50 s
# (cache loads instead of compiles): expected ~9 min. Another list: POINTS="8192x4096x8 512x4096x8" bash ...
# Files back: gpu.txt, sweep_fetch.json, sweep_fetch.png, sweep.log, phase1.log.
set -uo pipefail
GPU_SETUP_CACHE=1 source benchmarks/gpu/gpu_setup.sh
T0=$(date +%s)
ENVS=(FetchPush FetchPickAndPlace)
read -r -a PTS <<< "${POINTS:-2048x4096x2 2048x4096x8 2048x4096x32}"
(
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.14
  for env in "${ENVS[@]}"; do for pt in "${PTS[@]}"; do
    timeout 270 python3 benchmarks/sweep_presets.py --compile-only --envs "$env" --points "$pt" \
      > "/tmp/sweep_phase1_${env}_$pt.log" 2>&1 &
  done; done
  wait
)
echo "phase 1 (parallel compile) took $(( $(date +%s) - T0 )) s" | tee "$OUT/phase1.log"
grep -h -v -i warp /tmp/sweep_phase1_*.log | tail -n 40 >> "$OUT/phase1.log"
LEFT=$(( 575 - ($(date +%s) - T0) ))
N=$(( ${#ENVS[@]} * ${#PTS[@]} ))
MINUTES=$(python3 -c "print(round(max(0.3, ($LEFT / $N - 12) / 60), 2))")  # ~12 s per point for start-up and cache loads
echo "phase 2: $N points x $MINUTES min" | tee -a "$OUT/phase1.log"
timeout "$LEFT" python3 benchmarks/sweep_presets.py --envs "${ENVS[@]}" --points "${PTS[@]}" \
  --minutes-per-point "$MINUTES" --out "$OUT/sweep_fetch.json" 2>&1 | grep -v -i "warp\|^step " | tee "$OUT/sweep.log"
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/sweep.log"
