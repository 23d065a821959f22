"""What a training run shows on the console: the lines it prints at its start (`start_lines`), the progress
bar or one line per chunk (`Progress`), and the one-line summary of a chunk's metrics (`summary_line`).
Nothing here writes files; in a multi-process run only process 0 shows anything (`tqc_jax.run.training_run`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import List, Optional

from tqc_jax.config import to_dict
from tqc_jax.run.spec import RunSpec
from tqc_platform import startup


def summary_line(m: dict) -> str:
    parts = []
    if "eval_success" in m:
        parts.append(f"eval success {m['eval_success']:.3f}")
    if "eval_return" in m:
        parts.append(f"eval return {m['eval_return']:.1f}")
    if "train_return" in m:
        parts.append(f"train return {m['train_return']:.1f}")
    return ", ".join(parts)


def start_lines(spec: RunSpec, program, device: str, process_count: int = 1, her_note: Optional[str] = None) -> List[str]:
    """The lines a run prints before it trains: what trains where, the startup's phases (the first run of a
    process, `tqc_platform.startup`), the devices' layout and what they all-reduce,
    the config as JSON, the HER note, the buffer plan and the chunk schedule."""
    from tqc_jax.training.programs import describe_buffer

    cfg, k = spec.cfg, spec.num_seeds
    what = f", {k} seeds {program.seeds} vmapped" if k > 1 else ""
    physics = f" (physics {cfg.physics})" if cfg.physics != "default" else ""
    lines = [f"tqc-jax {cfg.algo} on {cfg.env}{physics}{what} | device: {device}"]
    lines += [line for line in [startup.CLOCK.report()] if line]  # the first run of a process only
    if program.num_devices > 1 or spec.host_env:
        lines.append(program.describe())
    if program.num_devices > 1:
        processes = f" over {process_count} processes" if process_count > 1 else ""
        lines.append(program.communication().describe() + processes)
    lines.append(json.dumps({"train": to_dict(cfg), "checkpoint": dataclasses.asdict(spec.checkpoint), "num_seeds": k},
                            default=str))
    if her_note:
        lines.append(her_note)
    lines.append(describe_buffer(program))
    loop = cfg.loop
    lines.append(f"{program.loop.total_env_steps:,} env steps{' per seed' if k > 1 else ''} in chunks of "
                 f"{loop.steps_per_chunk} vector steps x {loop.num_envs} envs; {loop.grad_updates_per_step} updates "
                 f"of batch {loop.batch_size} per vector step")
    return lines


class Progress:
    """tqdm progress bar over env steps with steps/s, updates, the latest eval metric and the ETA (or one
    line per chunk without a bar; nothing with `quiet`, a process other than 0 of a multi-process run)."""

    def __init__(self, total: int, start: int, enabled: bool, quiet: bool = False):
        self.bar = None
        self.quiet = quiet
        self.last_eval = ""
        if enabled and not quiet:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, unit="step", unit_scale=True, dynamic_ncols=True,
                            file=sys.stdout, smoothing=0.3)
        self.pos = start

    def update(self, step: int, m: dict) -> None:
        if "eval_success" in m:
            self.last_eval = f"succ={m['eval_success']:.2f}"
        elif "eval_return" in m:
            self.last_eval = f"ret={m['eval_return']:.1f}"
        if self.quiet:
            pass
        elif self.bar is None:
            print(f"step {step:,}  {m.get('sps', 0):,.0f} steps/s  {summary_line(m)}", flush=True)
        else:
            self.bar.update(step - self.pos)
            post = {"sps": f"{m.get('sps', 0):,.0f}", "updates": f"{int(m.get('total_updates', 0)):,}"}
            if self.last_eval:
                post["eval"] = self.last_eval
            self.bar.set_postfix(post, refresh=True)
        self.pos = step

    def close(self):
        if self.bar is not None:
            self.bar.close()


__all__ = ["Progress", "start_lines", "summary_line"]
