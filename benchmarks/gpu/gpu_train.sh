#!/usr/bin/env bash
# One device call: short TQC+HER training runs with the presets, for docs/RESULTS.md. Run from the repo root
# with .whl carried: bash ../shared/gpu/fetch-wheels.sh gymnasium-robotics==1.4.2 pettingzoo==1.28.0
# (the Fetch models are built from gymnasium-robotics's MJCF files; its __init__ imports pettingzoo).
# Usage: bash benchmarks/gpu/gpu_train.sh "ENV:MINUTES[:EXTRA ARGS]" ...
# A MuJoCo Playground env keeps its prefix ("playground:CheetahRun:8:--algo sac"; wheels: add playground==0.2.0
# lxml to fetch-wheels.sh, docs/ENV_PLAYGROUND.md); its run dir and log are named playground_CheetahRun.
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
mkdir -p /tmp/runs
for spec in "$@"; do
  prefix=""
  case "$spec" in playground:*) prefix="playground:"; spec="${spec#playground:}" ;; esac
  IFS=: read -r env minutes extra <<< "$spec"
  env="$prefix$env"; name="${env//:/_}"
  echo "=== $env for $minutes min ($extra)"
  # shellcheck disable=SC2086
  timeout $(( ${minutes%.*} * 60 + 150 )) python3 scripts/train.py --env "$env" --seed 0 --max-minutes "$minutes" \
    --run-dir "/tmp/runs/$name" --log.no-progress-bar --checkpoint.no-save-buffer $extra 2>&1 \
    | grep -v -i "warp\|adroit" | grep -v '^{"train' | tee "$OUT/$name.log" | tail -n 25
done
# Everything but the checkpoints comes back in one archive (the device returns at most 8 files).
tar czf "$OUT/runs.tgz" --exclude=checkpoints -C /tmp runs && ls -la "$OUT"
