#!/usr/bin/env bash
# One device call (issue 20): what XLA's GPU autotuning costs in compile time and buys in speed. For each level in
# LEVELS (default "default 0 2"; the second call: LEVELS="default 1 3 4" MIN=1.4), one cold run of the FetchPush
# preset (scripts/train.py, no persistent compilation cache, seed 0, MIN minutes on the run's clock, compilation
# included), with XLA_FLAGS=--xla_gpu_autotune_level=L ("default": XLA_FLAGS unset, XLA's own level). Per level:
# the compile seconds of the training chunk and of the evaluation (measured by the run), the first chunk's end,
# the steady env steps/s of the chunks after it (benchmarks/gpu/campaign.py seed_result) and the last eval success.
# Expected ~150 s per level at MIN=1.8 (imports and env build ~20 s, ~86 s to the first chunk, a few chunks, the
# final evaluation); a level that would not finish before 570 s is skipped and says so.
# Run from the repo root with .whl carried (bash ../shared/gpu/fetch-wheels.sh). Files back: gpu.txt,
# autotune.log, autotune.json, autotune.md. CPU check: GPU_SETUP_NO_INSTALL=1 ENV_NAME=inverted_pendulum
# TRAIN_ARGS="--total-steps 400" OUT=/tmp/x (the flag is accepted by the CPU backend and changes nothing there).
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
T0=$(date +%s)
LEVELS=${LEVELS:-default 0 2}
MIN=${MIN:-1.8}
ENV_NAME=${ENV_NAME:-FetchPush}
read -r -a TA <<< "${TRAIN_ARGS:-}"
NEED=$(python3 -c "print(int($MIN * 60 + 45))")
rm -rf /tmp/autotune && mkdir -p /tmp/autotune
for L in $LEVELS; do
  left=$(( 570 - ($(date +%s) - T0) ))
  if [ "$left" -lt "$NEED" ]; then echo "=== level $L: skipped, ${left} s left (needs ~${NEED} s)" | tee -a "$OUT/autotune.log"; continue; fi
  if [ "$L" = default ]; then pre=(env -u XLA_FLAGS); else pre=(env "XLA_FLAGS=--xla_gpu_autotune_level=$L"); fi
  echo "=== level $L (${pre[*]})" | tee -a "$OUT/autotune.log"
  "${pre[@]}" timeout "$left" python3 scripts/train.py --env "$ENV_NAME" --seed 0 --max-minutes "$MIN" --compile-cache off \
    --run-dir "/tmp/autotune/$L" --log.no-progress-bar --log.no-tensorboard --checkpoint.no-save-buffer "${TA[@]}" 2>&1 \
    | grep -v -i warp | grep -v '^{"train' | tee -a "$OUT/autotune.log" | tail -n 3
done
python3 - "$OUT" $LEVELS <<'PY' 2>&1 | tee -a "$OUT/autotune.log"
import json, sys
from pathlib import Path
sys.path.insert(0, "benchmarks/gpu")
from campaign import _rows, seed_result
out, levels = Path(sys.argv[1]), sys.argv[2:]
rows_out, md = [], ["| autotune level | compile: chunk / evaluation | first chunk done | steady env steps/s | env steps | last eval |",
                    "|---|---|---|---|---|---|"]
for lv in levels:
    d = Path("/tmp/autotune") / lv
    s = (json.loads((d / "summary.json").read_text()).get("summary", {}) if (d / "summary.json").is_file() else {})
    rows = _rows(d / "metrics.jsonl")
    key = "eval_success" if any("eval_success" in r for r in rows) else "eval_return"
    r = seed_result(rows, key, None, None) if rows else {}
    c = s.get("compile_s") or {}
    row = {"level": lv, "compile_s": c, "first_chunk_s": s.get("first_chunk_s"), "steady_env_steps_per_s":
           r.get("steady_env_steps_per_s"), "env_steps": r.get("env_steps"), "final": r.get("final"), "metric": key}
    rows_out.append(row)
    f = lambda x, p="{:.1f}": "-" if x is None else p.format(x)
    md.append(f"| {lv} | {f(c.get('chunk'))} s / {f(c.get('evaluate'))} s | {f(row['first_chunk_s'])} s | "
              f"{f(row['steady_env_steps_per_s'], '{:,.0f}')} | {f(row['env_steps'], '{:,}')} | "
              f"{f(row['final'], '{:.3f}')} ({key}) |")
(out / "autotune.json").write_text(json.dumps({"levels": rows_out, "markdown": "\n".join(md)}, indent=2))
(out / "autotune.md").write_text("\n".join(md) + "\n")
print("\n".join(md))
PY
echo "total: $(( $(date +%s) - T0 )) s" | tee -a "$OUT/autotune.log"
