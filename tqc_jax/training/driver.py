"""The one host driver: chunks, the evaluation schedule, the non-finite guard, progress, hooks, stop.

`train_chunks(program, carry)` works for every program (`tqc_jax.training.programs`: one run, seeds, devices; and the
host-env path of `tqc_jax.training.host_loop`): it calls `program.chunk` until `total_env_steps`, asking each chunk
for the evaluation when one is due at the step the chunk ends at (the evaluation runs inside the chunk's
program), turns each chunk's metrics into one dict of floats per run (`ChunkReport`), and after every chunk
calls `progress_fn(step, dicts)` and `on_chunk(carry, step, dicts)`; `on_chunk` returning True stops the run.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Optional

from tqc_jax.training.loop import EVAL_RETURN, EVAL_SUCCESS

# Loss and value metrics that must stay finite; a NaN/Inf in any of them stops training.
GUARDED = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean", "target_mean")

ProgressFn = Callable[[int, List[Dict[str, float]]], None]
ChunkHook = Callable[[Any, int, List[Dict[str, float]]], Any]


class NonFiniteError(FloatingPointError):
    """A loss or parameter became NaN/Inf. The message names the step and the metric (and the seed)."""


def check_finite(metrics: Dict[str, float], step: int) -> None:
    for k in GUARDED:
        if k in metrics and not math.isfinite(metrics[k]):
            raise NonFiniteError(f"non-finite {k} = {metrics[k]} in the chunk ending at env step {step}")


def has_eval(m: Dict[str, Any]) -> bool:
    return EVAL_RETURN in m or EVAL_SUCCESS in m


class ChunkReport:
    """The host side of each chunk for one run: metrics to floats (dropping the update metrics of warm-up
    chunks and the episode metrics of chunks where no episode ended), the non-finite guard, the evaluation
    schedule, and timing."""

    def __init__(self, metric_shapes: Dict[str, Any], eval_every: int, start_step: int, total_steps: int,
                 started_at: Optional[float] = None):
        self.update_keys = set(metric_shapes)
        self.every = eval_every
        self.total = total_steps
        self.start = start_step
        self.next_eval = (start_step // eval_every + 1) * eval_every if eval_every else None
        self.t0 = time.perf_counter() if started_at is None else started_at

    def metrics(self, host_metrics: Dict[str, Any], step: int) -> Dict[str, float]:
        m = {k: float(v) for k, v in host_metrics.items()}
        if m["updates"] == 0:  # still warming up: no update metrics to report
            m = {k: v for k, v in m.items() if k not in self.update_keys}
        if m["train_episodes"] == 0:
            m = {k: v for k, v in m.items() if not (k.startswith("train_") and k not in ("train_episodes", "train_reward"))}
        check_finite(m, step)
        return m

    def eval_due(self, step: int) -> bool:
        due = step >= self.total or (self.next_eval is not None and step >= self.next_eval)
        while self.next_eval is not None and self.next_eval <= step:
            self.next_eval += self.every
        return due

    def finish(self, m: Dict[str, float], step: int) -> None:
        elapsed = time.perf_counter() - self.t0
        m.update(env_steps=step, wall_time=elapsed, sps=(step - self.start) / max(elapsed, 1e-9))


def train_chunks(program, carry=None, progress_fn: Optional[ProgressFn] = None, on_chunk: Optional[ChunkHook] = None,
        started_at: Optional[float] = None):
    """Runs `program` from `carry` (default `program.init()`) to `program.loop.total_env_steps` (whole chunks).
    `started_at` (a `time.perf_counter()` value, default now) is where the `wall_time` metric counts from.

    Returns the carry and one metric history per run (lists of per-chunk dicts; with K > 1 each dict also
    has `seed`). A NaN/Inf loss raises `NonFiniteError` naming the step, the metric and (K > 1) the seed."""
    loop, total = program.loop.cfg.loop, program.loop.total_env_steps
    carry = program.init() if carry is None else carry
    start = program.env_steps(carry)
    batched = program.num_runs > 1
    reports = [ChunkReport(program.loop.agent.metric_shapes(), loop.eval_every, start, total, started_at)
               for _ in program.seeds]
    histories: List[List[Dict[str, float]]] = [[] for _ in program.seeds]
    step = start
    while step < total:
        begin, end = step, program.chunk_end(step)
        due = reports[0].eval_due(end)  # every run has the same schedule
        carry, metrics = program.chunk(carry, eval_step=end if due else None)
        step = program.env_steps(carry)
        if step != end:
            raise RuntimeError(f"the chunk from env step {begin} ended at {step}, not at {end}")
        ms = []
        for seed, report, host in zip(program.seeds, reports, program.split_metrics(metrics)):
            try:
                ms.append(report.metrics(host, step))
            except NonFiniteError as e:
                if batched:
                    raise NonFiniteError(f"seed {seed}: {e}") from None
                raise
        for seed, m, report, hist in zip(program.seeds, ms, reports, histories):
            report.finish(m, step)
            if batched:
                m["seed"] = seed
            hist.append(m)
        if progress_fn is not None:
            progress_fn(step, ms)
        if on_chunk is not None and on_chunk(carry, step, ms):
            break
    return carry, histories
