#!/usr/bin/env bash
# One device call (issue 29, item 2): does the training chunk's cold GPU compile grow with G, and why.
# benchmarks/dump_hlo.py on the FetchPush preset at G = 8 16 32 64 (VALUES), in one process (env built once,
# no persistent compilation cache, one small warm-up compile first), each G: StableHLO ops, optimised HLO
# instructions / fusions / while loops with their trip counts / gathers, compile seconds; with DUMP=1 (default)
# XLA's dump of the chunk module (before and after optimisation, and after every pass matching PASS_RE,
# default the unrolling passes) as $OUT/hlo/chunk_loop_grad-updates-per-step_<G>.tar.xz for the G in KEEP_DUMPS
# (default "8 32": a call returns at most 8 files; every G's dumps are analysed in the JSON all the same; an
# archive over 15 MiB keeps only the module before and after optimisation).
# Levers (XLA_EXTRA, added to XLA_FLAGS), each checked in a small process first (an unknown flag aborts XLA;
# a refused one is dropped and named), e.g.
#   XLA_EXTRA="--xla_gpu_enable_while_loop_unrolling=WHILE_LOOP_UNROLLING_NO_UNROLL"
#   XLA_EXTRA="--xla_gpu_autotune_level=0"           (flag names checked in jaxlib 0.10.2's XLA; 0.11 keeps them)
# FLAG=--loop.steps-per-chunk VALUES="25 50 100" varies the chunk length instead of G.
# Expected device time: wheel install ~30 s, imports and env build ~35 s, then per G its lowering (~10 s) and
# compile (65 s at G 8, 95 s at G 32 on the H200, 2026-12-21; G 16 and 64 unknown): ~8 min for 8 16 32 64.
# The JSON is written after every G (a call cut by its timeout keeps the G values done). Files back: gpu.txt,
# compile_g.{json,md,log}, hlo/*.tar.xz (two, at most 15 MiB each): 6 files.
# CPU check: GPU_SETUP_NO_INSTALL=1 ENV_NAME=PointMaze_UMaze VALUES="8 32" TRAIN_ARGS="--num-envs 16
#   --loop.batch-size 64 --loop.steps-per-chunk 10 --loop.num-eval-envs 16 --buffer.capacity 20000" OUT=/tmp/x
set -uo pipefail
T0=$(date +%s)
source benchmarks/gpu/gpu_setup.sh
ENV_NAME=${ENV_NAME:-FetchPush}
VALUES=${VALUES:-8 16 32 64}
FLAG=${FLAG:---loop.grad-updates-per-step}
PASS_RE=${PASS_RE:-unroll}
read -r -a TA <<< "${TRAIN_ARGS:-}"
read -r -a VA <<< "$VALUES"
kept=()
for f in ${XLA_EXTRA:-}; do
  if XLA_FLAGS="$f" timeout 120 python3 -c "import jax, jax.numpy as jnp; jax.block_until_ready(jax.jit(lambda x: x + 1)(jnp.ones(3)))" \
      > /dev/null 2>&1; then kept+=("$f"); else echo "XLA flag refused here, dropped: $f" | tee -a "$OUT/compile_g.log"; fi
done
export XLA_EXTRA="${kept[*]:-}"
DUMP_ARGS=()
read -r -a KA <<< "${KEEP_DUMPS:-8 32}"
if [ "${DUMP:-1}" = 1 ]; then DUMP_ARGS=(--dump "$OUT/hlo" --pass-re "$PASS_RE" --keep-dumps "${KA[@]}"); fi
left=$(( 580 - ($(date +%s) - T0) ))
echo "XLA_EXTRA='$XLA_EXTRA'; $ENV_NAME $FLAG ${VA[*]}; ${left} s left" | tee -a "$OUT/compile_g.log"
timeout "$left" python3 benchmarks/dump_hlo.py --env "$ENV_NAME" --flag="$FLAG" --values "${VA[@]}" "${DUMP_ARGS[@]}" \
  --out "$OUT/compile_g.json" -- "${TA[@]}" 2>&1 | grep -v -i warp | tee -a "$OUT/compile_g.log" | tail -n 30
[ -f "$OUT/compile_g.md" ] && cat "$OUT/compile_g.md"
ls -la "$OUT/hlo" 2>/dev/null | tail -n 6
echo "total: $(( $(date +%s) - T0 )) s"
