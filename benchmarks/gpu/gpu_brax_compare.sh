#!/usr/bin/env bash
# One device call: Brax's own SAC vs our SAC and our TQC (benchmarks/brax_sac_compare.py) on Brax MJX ant and
# halfcheetah, 1024 envs, batch 4096, 8 updates per vector step, 256x256 networks, 70 s of wall-clock each
# (compilation and evaluations included; 128 evaluation episodes every 1M env steps). 2 envs x 3 algorithms
# x 70 s (+ up to one epoch or chunk and one evaluation past it) + set-up: expected ~8.5-9 min. Run from the repo root with .whl carried (bash ../shared/gpu/fetch-wheels.sh;
# NO_ROBOTICS=1 is enough here). Files back: gpu.txt, brax_compare.json (markdown table inside), .md, .log.
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
T0=$(date +%s)
BUDGET=${BUDGET:-70}
timeout 560 python3 benchmarks/brax_sac_compare.py --envs ant halfcheetah --num-envs 1024 --batch-size 4096 \
  --updates 8 --hidden 256 256 --eval-every 1000000 --eval-envs 128 --budget-s "$BUDGET" \
  --out "$OUT/brax_compare.json" 2>&1 | grep -v -i "warp\|^step " | tee "$OUT/brax_compare.log"
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/brax_compare.log"
