#!/usr/bin/env bash
# One device call: a results campaign (benchmarks/gpu/campaign.py) -- several training tasks at once on the card,
# everything under $OUT in at most 8 files. Run from the repo root with .whl carried (bash ../shared/gpu/fetch-wheels.sh).
# Usage: bash benchmarks/gpu/gpu_campaign.sh [--budget-s S] ENV:K[:EXTRA ARGS] ...   (K vmapped seeds per task)
# The default budget (540 s) leaves ~45 s of the 10-minute call for the wheel install and the transfer back.
set -uo pipefail
source benchmarks/gpu/gpu_setup.sh
python3 benchmarks/gpu/campaign.py run --out "$OUT" "$@" 2>&1 | grep -v -i "warp"
