#!/usr/bin/env bash
# One device call: where a training chunk's time goes (benchmarks/profile_loop.py) for the Fetch presets
# (Push, PickAndPlace, Slide) at their preset sizes (2048 envs, batch 4096, G 8, K 50, 1000 eval episodes).
# Run from the repo root with .whl carried (bash ../shared/gpu/fetch-wheels.sh).
# Phase 1 compiles every part of the three presets in three parallel processes (--compile-only, uncached compile
# times, ~4-5 min) into a persistent XLA cache; phase 2 times each preset alone on the GPU (cache loads; the
# table's compile column comes from phase 1 via --compile-from), ~80 s each. Expected total ~9 min.
# TRACE=0 skips the jax.profiler trace of one FetchPush chunk + evaluation ($OUT/trace_FetchPush.tgz[.partNN]).
# Files back: gpu.txt, profile.log, profile_<task>.json x3 (markdown table inside), phase1.tgz, trace parts.
set -uo pipefail
GPU_SETUP_CACHE=1 source benchmarks/gpu/gpu_setup.sh
T0=$(date +%s)
TASKS=(FetchPush FetchPickAndPlace FetchSlide)
mkdir -p /tmp/prof
(
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
  for t in "${TASKS[@]}"; do
    timeout 330 python3 benchmarks/profile_loop.py --env "$t" --compile-only --out "/tmp/prof/phase1_$t.json" \
      > "/tmp/prof/phase1_$t.log" 2>&1 &
  done
  wait
)
echo "phase 1 (parallel compile) took $(( $(date +%s) - T0 )) s" | tee "$OUT/profile.log"
grep -h -v -i warp /tmp/prof/phase1_*.log | tail -n 30 | tee -a "$OUT/profile.log"
for t in "${TASKS[@]}"; do
  trace=()
  if [ "${TRACE:-1}" = 1 ] && [ "$t" = FetchPush ]; then trace=(--trace /tmp/prof/trace_FetchPush); fi
  from=()
  [ -f "/tmp/prof/phase1_$t.json" ] && from=(--compile-from "/tmp/prof/phase1_$t.json")
  left=$(( 585 - ($(date +%s) - T0) ))
  if [ "$left" -lt 60 ]; then echo "=== $t: skipped, ${left} s left" | tee -a "$OUT/profile.log"; continue; fi
  echo "=== $t (phase 2, ${left} s left)" | tee -a "$OUT/profile.log"
  timeout "$left" python3 benchmarks/profile_loop.py --env "$t" --repeats 3 --fill 1 "${from[@]}" "${trace[@]}" \
    --out "/tmp/prof/profile_$t.json" 2>&1 | grep -v -i warp | tee -a "$OUT/profile.log"
  cp "/tmp/prof/profile_$t.json" "$OUT/" 2>/dev/null
done
tar czf "$OUT/phase1.tgz" -C /tmp/prof $(cd /tmp/prof && ls phase1_* profile_*.md 2>/dev/null)
if [ -d /tmp/prof/trace_FetchPush ]; then
  tar czf /tmp/prof/trace_FetchPush.tgz -C /tmp/prof trace_FetchPush
  split -b 15M -d /tmp/prof/trace_FetchPush.tgz "$OUT/trace_FetchPush.tgz.part"
  n=$(ls "$OUT"/trace_FetchPush.tgz.part* | wc -l)
  if [ "$n" -gt 2 ]; then rm -f "$OUT"/trace_FetchPush.tgz.part*; echo "trace: $n parts of 15 MiB, too many to send back; dropped" | tee -a "$OUT/profile.log"; fi
fi
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/profile.log"; ls -la "$OUT"
