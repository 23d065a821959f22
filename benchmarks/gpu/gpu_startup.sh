#!/usr/bin/env bash
# One device call (issue 35, item 1; queue item h1): seconds from process start to the run's start lines on the
# GPU, FetchPush preset, this checkout against .baseline (ca0b679: the code of issue 35's 37.5 s cold start, 26.1 s
# of it the Fetch env constants compiled in MJX), cold (--compile-cache off: a fresh machine) and warm (a
# compile cache filled by one launch first: ca0b679 then loads its constants from it; this checkout compiles
# no MJX program before its start lines, so its two modes are alike), REPEATS (default 3) interleaved launches each,
# medians and the ratio (benchmarks/startup.py; each launch is killed at its start line, so nothing is compiled
# or allocated but the baseline's env constants). This checkout's launches also print their own phases
# (tqc_platform.startup: imports, arguments, backend, env and program with the mujoco.mjx import and the env
# constants, now C MuJoCo on the host). Before the call, on the CPU, from the repo root:
#   bash ../shared/gpu/fetch-wheels.sh && rm -f .whl/pyopengl-*.whl .whl/glfw-*.whl
#   rm -rf .baseline && mkdir -p .baseline && git archive ca0b679 scripts tqc_jax envs tqc_platform | tar -x -C .baseline && echo ca0b679 > .baseline/REVISION
# and carry [".whl", ".baseline"] (.baseline is git-ignored, 0.6 MB). Expected device time: wheel install ~30 s,
# then 2 + 4 x REPEATS launches of ~37 s (baseline cold), ~10 s (baseline warm, this checkout): ~5 min at
# REPEATS=3. Files back: gpu.txt, startup.{json,md,log}. CPU check: GPU_SETUP_NO_INSTALL=1 ENV_NAME=inverted_pendulum
# REPEATS=1 OUT=/tmp/x (with .baseline unpacked as above).
set -uo pipefail
T0=$(date +%s)
source benchmarks/gpu/gpu_setup.sh
ENV_NAME=${ENV_NAME:-FetchPush}
REPEATS=${REPEATS:-3}
if [ ! -f .baseline/scripts/train.py ]; then
  echo ".baseline/scripts/train.py missing: carry .baseline (see the header of this script)" | tee "$OUT/startup.log"; exit 2
fi
left=$(( 580 - ($(date +%s) - T0) ))
timeout "$left" python3 benchmarks/startup.py --env "$ENV_NAME" --repeats "$REPEATS" --baseline .baseline \
  --timeout-s 240 --out "$OUT/startup.json" 2>&1 | grep -v -i warp | tee "$OUT/startup.log"
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/startup.log"
