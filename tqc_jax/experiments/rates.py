"""The GPU time a grid will take, estimated before it starts from the env steps/s measured so far (`RATES`).

Each `Rate` is one measured program of this project's loop: `runs` vmapped runs (1: a lone run) of a task and
algorithm on a card, at loop sizes `sizes` (num_envs, batch_size, grad_updates_per_step; `tqc_jax.experiments.utd`),
each run at `per_run` env steps/s with the compile left out (evaluations included where the source has them), and
the program's compile seconds where they were measured; all with the env's default physics (`TrainConfig.physics`).
A program is estimated only from rates at its own sizes and physics; a task, algorithm, size or physics without one
is "unmeasured", and the estimate says so instead of guessing.

A program of R runs from a rate measured with K runs (the K nearest R; on a tie the larger):
* K > 1: max(R / K, 1) x env_steps / per_run. Fewer runs than measured are taken to run no faster each, more runs
  to share the card's measured throughput (K x per_run in all): both err long.
* K = 1 < R: R x env_steps / (VMAP_GAIN x per_run): vmapped runs are cheaper than as many separate ones.
  VMAP_GAIN = 1.40, measured on an H200 at the locomotion preset's sizes (docs/EXPERIMENTS.md, "The paper's
  claims on a GPU"): 5 seeds of ant TQC vmapped at 26,189 env steps/s each over the cell's whole run against one
  run's 93,688, 5 x 26,189 / 93,688 = 1.40. Compile left out of both (the `RATES` rows), the gain is 1.64 (TQC:
  5 x 30,726 / 93,688) and 1.81 (SAC: 5 x 48,809 / 134,851), so 1.40 errs long too.
The measured compile is added once per program (none where it was not measured). The table and its sources are
also in docs/BENCHMARKS.md ("GPU time estimates"); add a row there and here when a GPU run measures one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

from tqc_jax.experiments.utd import TABLE as UTD_TABLE
from tqc_jax.experiments.utd import Sizes

PRESET = Sizes(num_envs=1024, batch_size=4096, grad_updates_per_step=8)
"""The locomotion preset's loop sizes (8 updates of 4096 per vector step of 1024 envs: 1/128 updates per env step)."""
UTD_0125 = UTD_TABLE[0.125].sizes
"""--utd 0.125: 16 updates of 1024 per vector step of 128 envs."""

VMAP_GAIN = 1.40
"""Summed env steps/s of K > 1 vmapped runs over one lone run's, where only a lone run's rate is measured."""


def from_wall(env_steps: int, wall_s: float, compile_s: float) -> float:
    """One run's env steps/s of a measured program: its env steps per run over its wall-clock less its compile."""
    return env_steps / (wall_s - compile_s)


@dataclass(frozen=True)
class Rate:
    """One measured program: `runs` vmapped runs at `sizes`, each at `per_run` env steps/s (compile excluded)."""

    env: str
    algo: str
    card: str
    sizes: Sizes
    runs: int
    per_run: float
    source: str
    compile_s: Optional[float] = None
    physics: str = "default"
    """The env's MJX solver options (`TrainConfig.physics`) it was measured with."""


_BRAX = "shared/gpu-evidence/2026-12-21_h200 (brax_compare_ant_165s, commit b8fc436, one run of 165 s, steady rate)"
_BENCH = 'docs/BENCHMARKS.md "GPU: NVIDIA H100" whole-loop table (bench_core.py, 2026-12-14, one run, no evaluations)'
_GRID = ("docs/results/experiments/gpu_2026-12-22_h200/ant/cells/*/summary.json (commit b8fc436, 5 seeds vmapped, "
         "5,017,600 env steps: wall_time_s less compile_s)")
_UTD = ("docs/results/gpu/2026-12-24_h200/ant_utd0.125_*.summary.json (commit ca0b679, 5 seeds vmapped, "
        "1,011,200 env steps: wall_time_s less compile_s)")
_HOPPER = ("docs/results/gpu/2026-12-24_h200/hopper_utd0.125_*.log (commit ca0b679, 5 seeds vmapped, stopped by "
           "--max-minutes at 409,600 / 588,800 env steps: the loop's clock at its last line less the compile)")
_MAP = ("docs/results/experiments/utd_map/2026-12-25_h100/ant_utd*/summary.json (commit 2274156, 5 seeds vmapped, "
        "1,011,200 env steps: wall_time_s less compile_s)")
_MAP_H200 = ("docs/results/experiments/utd_map/2026-12-25_h200/ant_utd0.5_*/summary.json and logs (commit 8b11abf, "
             "5 seeds vmapped, 1,011,200 env steps: wall_time_s less the log's chunk compile)")
UTD_0008, UTD_003, UTD_05 = UTD_TABLE[0.008].sizes, UTD_TABLE[0.03].sizes, UTD_TABLE[0.5].sizes

RATES: Tuple[Rate, ...] = (
    Rate("ant", "tqc", "H200", PRESET, 1, 93_688, _BRAX),
    Rate("ant", "sac", "H200", PRESET, 1, 134_851, _BRAX),
    Rate("ant", "tqc", "H100", PRESET, 1, 111_394, _BENCH),
    Rate("halfcheetah", "tqc", "H100", PRESET, 1, 31_494, _BENCH),
    Rate("ant", "tqc", "H200", PRESET, 5, from_wall(5_017_600, 197.1, 33.8), _GRID, compile_s=33.8),
    Rate("ant", "sac", "H200", PRESET, 5, from_wall(5_017_600, 129.8, 27.0), _GRID, compile_s=27.0),
    Rate("ant", "tqc", "H200", UTD_0125, 5, from_wall(1_011_200, 206.7, 48.1), _UTD, compile_s=48.1),
    Rate("ant", "sac", "H200", UTD_0125, 5, from_wall(1_011_200, 139.7, 32.8), _UTD, compile_s=32.8),
    Rate("hopper", "tqc", "H200", UTD_0125, 5, from_wall(409_600, 409_600 / 1_807, 36.0), _HOPPER, compile_s=36.0),
    Rate("hopper", "sac", "H200", UTD_0125, 5, from_wall(588_800, 588_800 / 2_601, 38.7), _HOPPER, compile_s=38.7),
    Rate("ant", "tqc", "H100", UTD_0008, 5, from_wall(1_011_200, 102.8, 34.8), _MAP, compile_s=34.8),
    Rate("ant", "sac", "H100", UTD_0008, 5, from_wall(1_011_200, 102.8, 33.9), _MAP, compile_s=33.9),
    Rate("ant", "tqc", "H100", UTD_003, 5, from_wall(1_011_200, 145.2, 52.4), _MAP, compile_s=52.4),
    Rate("ant", "sac", "H100", UTD_003, 5, from_wall(1_011_200, 105.6, 31.4), _MAP, compile_s=31.4),
    Rate("ant", "tqc", "H200", UTD_05, 5, from_wall(1_011_200, 504.9, 67.4), _MAP_H200, compile_s=67.4),
    Rate("ant", "sac", "H200", UTD_05, 5, from_wall(1_011_200, 303.9, 51.2), _MAP_H200, compile_s=51.2),
)
"""Every measured program. hopper's wall-clock is its log's last line: env steps over the steps/s printed there."""


@dataclass(frozen=True)
class CardTime:
    """A program's estimate on one card: training seconds, the compile (None: not measured), the rate used."""

    seconds: float
    compile_s: Optional[float]
    rate: Rate

    @property
    def total_s(self) -> float:
        return self.seconds + (self.compile_s or 0.0)


@dataclass(frozen=True)
class Estimate:
    """One program's estimate: its label, runs x env steps per run, its sizes, and per card a `CardTime` or None."""

    label: str
    runs: int
    env_steps: int
    sizes: Sizes
    per_card: Dict[str, Optional[CardTime]]
    physics: str = "default"


def cards() -> List[str]:
    return sorted({r.card for r in RATES})


def find_rate(env: str, algo: str, card: str, sizes: Sizes, runs: int, rates: Sequence[Rate] = RATES,
              physics: str = "default") -> Optional[Rate]:
    """The rate measured for (env, algo, card) at exactly `sizes` and `physics` with the run count nearest `runs` (a
    tie: the larger), or None."""
    key = (env, algo, card, tuple(sizes), physics)
    found = [r for r in rates if (r.env, r.algo, r.card, tuple(r.sizes), r.physics) == key]
    return min(found, key=lambda r: (abs(r.runs - runs), -r.runs)) if found else None


def training_seconds(rate: Rate, runs: int, env_steps: int) -> float:
    """The seconds `runs` vmapped runs of `env_steps` each take at `rate` (the rules of this module's docstring)."""
    if rate.runs == 1 and runs > 1:
        return runs * env_steps / (VMAP_GAIN * rate.per_run)
    return max(runs / rate.runs, 1.0) * env_steps / rate.per_run


def estimate(label: str, env: str, algo: str, runs: int, env_steps: int, sizes: Sizes,
             rates: Sequence[Rate] = RATES, physics: str = "default") -> Estimate:
    """A program of `runs` runs of `env_steps` each at loop `sizes` and `physics`, on every card with a rate for it."""
    per_card: Dict[str, Optional[CardTime]] = {}
    for card in sorted({r.card for r in rates}):
        rate = find_rate(env, algo, card, sizes, runs, rates, physics)
        per_card[card] = None if rate is None else CardTime(training_seconds(rate, runs, env_steps), rate.compile_s, rate)
    return Estimate(label, runs, env_steps, Sizes(*sizes), per_card, physics)


def _card_text(card: str, t: CardTime, runs: int) -> str:
    how = (f"one run's rate x {VMAP_GAIN:.2f} for vmapped runs" if t.rate.runs == 1 and runs > 1
           else f"rate of {t.rate.runs} vmapped runs" if t.rate.runs > 1 else "one run's rate")
    comp = f", compile {t.compile_s / 60:.1f} min of it" if t.compile_s is not None else ", compile not measured"
    return f"{card} {t.total_s / 60:.1f} min ({how}{comp})"


def sizes_text(sizes: Sizes) -> str:
    return f"{sizes.num_envs} envs, batch {sizes.batch_size}, G {sizes.grad_updates_per_step}"


def describe(estimates: Sequence[Estimate]) -> List[str]:
    """The lines the grid prints: one per program, then the total per card (unmeasured programs counted apart)."""
    lines = ["GPU time estimate (env steps/s measured per task, algorithm, card and loop sizes: "
             "tqc_jax/experiments/rates.py; compiles added where measured):"]
    for e in estimates:
        known = [_card_text(card, t, e.runs) for card, t in e.per_card.items() if t is not None]
        physics = f", physics {e.physics}" if e.physics != "default" else ""
        what = "; ".join(known) if known else "unmeasured (no rate for this task and algorithm at these sizes)"
        lines.append(f"  {e.label}: {e.runs} runs x {e.env_steps:,} env steps at {sizes_text(e.sizes)}{physics}: {what}")
    for card in sorted({c for e in estimates for c in e.per_card}):
        known = [e.per_card[card].total_s for e in estimates if e.per_card.get(card) is not None]
        missing = sum(e.per_card.get(card) is None for e in estimates)
        if not known:
            lines.append(f"  total on {card}: unmeasured ({missing} program(s) without a rate)")
        else:
            lines.append(f"  total on {card}: {sum(known) / 60:.1f} min"
                         + (f" + {missing} unmeasured program(s)" if missing else ""))
    sources = sorted({t.rate.source for e in estimates for t in e.per_card.values() if t is not None})
    lines += [f"  rate source: {s}" for s in sources]
    return lines


__all__ = ["RATES", "Rate", "PRESET", "UTD_0125", "VMAP_GAIN", "CardTime", "Estimate", "from_wall", "find_rate",
           "training_seconds", "estimate", "describe", "cards", "sizes_text"]
