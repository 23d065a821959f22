"""The GPU time a grid will take, estimated before it starts from the env steps/s measured so far (`RATES`).

Each rate is ONE run's steady env steps/s of this project's loop (evaluations included where the source says
so), per (task, algorithm, card), at the sizes it was measured with (`MEASURED_AT`: the locomotion preset's 1024
envs, batch 4096, 8 updates per vector step, 256 x 256 networks; TQC 3 x 25 atoms). A program of R runs (K seeds,
or G cells x K seeds vmapped) is assumed to cost R times one run: vmapped seeds have no GPU measurement yet, and
a card that one run leaves partly idle would do better. A task or algorithm without a rate is "unmeasured"; the
estimate names it instead of guessing. The table and its sources are also in docs/BENCHMARKS.md ("GPU time
estimates"); add a row there and here when a GPU run measures one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

EVIDENCE = "shared/gpu-evidence/2026-12-21_h200 (brax_compare_ant_165s, commit b8fc436, 165 s per run)"
BENCH = 'docs/BENCHMARKS.md "GPU: NVIDIA H100" whole-loop table (bench_core.py, 2026-12-14, no evaluations)'

RATES: Dict[Tuple[str, str, str], Tuple[float, str]] = {
    ("ant", "tqc", "H200"): (93_688, EVIDENCE),
    ("ant", "sac", "H200"): (134_851, EVIDENCE),
    ("ant", "tqc", "H100"): (111_394, BENCH),
    ("halfcheetah", "tqc", "H100"): (31_494, BENCH),
}
"""(task, algo, card) -> (one run's env steps/s, where it was measured)."""

MEASURED_AT = {"num_envs": 1024, "batch_size": 4096, "grad_updates_per_step": 8}
"""The loop sizes every rate of `RATES` was measured at."""


@dataclass(frozen=True)
class Estimate:
    """One program's estimate: its label, runs x env steps per run, and per card (seconds, source) or None."""

    label: str
    runs: int
    env_steps: int
    per_card: Dict[str, Optional[Tuple[float, str]]]
    note: str = ""


def cards() -> List[str]:
    return sorted({card for _, _, card in RATES})


def estimate(label: str, env: str, algo: str, runs: int, env_steps: int, loop_sizes: Dict[str, int]) -> Estimate:
    """The seconds a program of `runs` runs of `env_steps` each takes on every card with a rate for (env, algo)."""
    per_card = {}
    for card in cards():
        rate = RATES.get((env, algo, card))
        per_card[card] = None if rate is None else (runs * env_steps / rate[0], rate[1])
    differs = {k: v for k, v in loop_sizes.items() if MEASURED_AT.get(k) != v}
    note = ("; rates measured at " + ", ".join(f"{k} {v}" for k, v in MEASURED_AT.items())
            + ", this program has " + ", ".join(f"{k} {v}" for k, v in differs.items())) if differs else ""
    return Estimate(label, runs, env_steps, per_card, note)


def describe(estimates: Sequence[Estimate]) -> List[str]:
    """The lines the grid prints: one per program, then the total per card (unmeasured programs counted apart)."""
    lines = ["GPU time estimate (one run's env steps/s per task and card, from tqc_jax/experiments/rates.py; a "
             "program of R runs is taken as R runs' time; compiles not included):"]
    for e in estimates:
        times = [f"{card} {t / 60:.1f} min" for card, v in e.per_card.items() if v is not None for t in (v[0],)]
        what = ", ".join(times) if times else "unmeasured (no rate for this task and algorithm)"
        lines.append(f"  {e.label}: {e.runs} runs x {e.env_steps:,} env steps: {what}{e.note}")
    for card in cards():
        known = [e.per_card[card][0] for e in estimates if e.per_card[card] is not None]
        missing = sum(e.per_card[card] is None for e in estimates)
        if not known:
            lines.append(f"  total on {card}: unmeasured ({missing} program(s) without a rate)")
        else:
            lines.append(f"  total on {card}: {sum(known) / 60:.1f} min"
                         + (f" + {missing} unmeasured program(s)" if missing else ""))
    sources = sorted({v[1] for e in estimates for v in e.per_card.values() if v is not None})
    lines += [f"  rate source: {s}" for s in sources]
    return lines


__all__ = ["RATES", "MEASURED_AT", "Estimate", "estimate", "describe", "cards"]
