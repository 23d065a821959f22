#!/usr/bin/env bash
# One device call: updates/s of the FetchPush preset's TQC update (2 critics x 25 atoms, d = 2, 512x512x512,
# 8 updates per jitted call) at batch 1024 and 4096 for each option: default, top_k, bf16, top_k+bf16,
# tf32 and highest matmul precision (benchmarks/bench_update.py), plus whether float32 matmuls at the default
# precision already round like TF32 on this card. Run from the repo root with .whl carried
# (bash ../shared/gpu/fetch-wheels.sh). 12 compilations of ~20 s and a few seconds of timing each:
# expected ~4-5 min. Files back: gpu.txt, update.json (markdown table inside), update.md, update.log.
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
T0=$(date +%s)
timeout 540 python3 benchmarks/bench_update.py --env FetchPush --batches 4096 1024 --updates 8 --repeats 5 \
  --out "$OUT/update.json" 2>&1 | grep -v -i warp | tee "$OUT/update.log"
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/update.log"
