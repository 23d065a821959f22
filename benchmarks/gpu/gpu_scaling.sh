#!/usr/bin/env bash
# One device call on a machine of N GPUs (kind nvidia-h100-x2 / -x4 / -x8): data-parallel scaling of --devices N
# (tqc_jax/training/parallel.py) on Brax MJX ant, docs/BENCHMARKS.md "Several GPUs". Two runs of MIN minutes each (default
# 3.5, compilation included): weak scaling (4096 envs and batch 4096 per GPU) and strong scaling (8192 envs,
# batch 8192 in all), no evaluation; then env steps per second over each whole run. Run N=1 on a one-GPU machine
# for the baseline. Run from the repo root with .whl carried. Usage: bash benchmarks/gpu/gpu_scaling.sh N
# Files back: gpu.txt, topo.txt, scaling.log, scaling.json. CPU check of the plumbing:
#   GPU_SETUP_NO_INSTALL=1 OUT=/tmp/x ENV_NAME=inverted_pendulum PER_GPU=4 STRONG=8 MIN=0.5 bash benchmarks/gpu/gpu_scaling.sh 1
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
N=${1:?usage: bash benchmarks/gpu/gpu_scaling.sh N}
T0=$(date +%s)
MIN=${MIN:-3.5}
ENV_NAME=${ENV_NAME:-ant}
PER_GPU=${PER_GPU:-4096}
STRONG=${STRONG:-8192}
(nvidia-smi topo -m 2>/dev/null || echo "no nvidia-smi topo") > "$OUT/topo.txt"
rm -rf /tmp/scaling && mkdir -p /tmp/scaling
for mode in weak strong; do
  if [ "$mode" = weak ]; then envs=$((PER_GPU * N)); else envs=$STRONG; fi
  echo "=== $mode: $N device(s), $envs envs, batch $envs" | tee -a "$OUT/scaling.log"
  timeout $(python3 -c "print(int($MIN * 60 + 90))") python3 scripts/train.py --env "$ENV_NAME" --devices "$N" \
    --num-envs "$envs" --loop.batch-size "$envs" --total-steps 100000000 --max-minutes "$MIN" --loop.eval-every 0 \
    --log.no-progress-bar --log.no-tensorboard --checkpoint.no-save-buffer --run-dir "/tmp/scaling/$mode-$N" 2>&1 \
    | grep -v -i warp | grep -v '^{"train' | tee -a "$OUT/scaling.log" | tail -n 3
done
python3 - "$N" "$OUT/scaling.json" <<'PY' | tee -a "$OUT/scaling.log"
import json, sys
from pathlib import Path
n, rows = int(sys.argv[1]), []
for mode in ("weak", "strong"):
    f = Path(f"/tmp/scaling/{mode}-{n}/summary.json")
    s = json.loads(f.read_text()).get("summary", {}) if f.is_file() else {}
    rate = s["env_steps"] / s["wall_time_s"] if s.get("env_steps") and s.get("wall_time_s") else None
    rows.append({"mode": mode, "devices": n, "env_steps": s.get("env_steps"), "wall_time_s": s.get("wall_time_s"),
                 "env_steps_per_s": rate, "compile_s": s.get("compile_s"), "device": s.get("device")})
    print(f"{mode}, {n} device(s): {rate or 0:,.0f} env steps/s over the whole run ({s.get('env_steps')} env steps)")
Path(sys.argv[2]).write_text(json.dumps(rows, indent=2))
PY
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/scaling.log"
