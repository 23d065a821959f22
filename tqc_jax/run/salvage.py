"""What a resume finds missing or damaged in its run directory, and says, before it writes anything.

A resume may have to go on from other settings than the run's config file, or start again from env step 0.
That may be right; doing it silently is not. `set_aside_for_resume` (called by `tqc_jax.run.training_run` under
the run directory's lock) keeps every such file beside the new ones and returns one line per finding (what it
found, what the resume does, where the old files went), which the run prints on stderr:

* config files a resume passes over (`tqc_jax.run.outputs.damaged_config_files`: unreadable, or a JSON list or
  other value without run settings) are renamed ``config.json.damaged-<n>`` (the first free n); the run goes on
  with the settings of the newest readable config file, else of its newest checkpoint, and writes config.json
  again from them when none is left;
* no config file at all (checkpoints only): the settings come from the newest checkpoint, config.json is
  written again;
* unfinished checkpoints (`tqc_jax.run.checkpoint.unfinished_checkpoints`: ``<S>.orbax-checkpoint-tmp*`` from a
  save that was killed or ran out of disk space, which orbax's writer would delete) are moved into
  ``checkpoints.unfinished-<n>/`` beside ``checkpoints/``; the run goes on from the newest finished one;
* no finished checkpoint: the run starts again from env step 0, and its logged rows go to
  ``metrics.discarded.jsonl`` (`tqc_jax.run.logger`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional, Sequence

from tqc_jax.run.checkpoint import list_steps, unfinished_checkpoints
from tqc_jax.run.outputs import config_files, damaged_config_files
from tqc_platform.files import free_name


def set_aside_for_resume(run_dir: Path, seed_dirs: Sequence[Path]) -> List[str]:
    """Moves the damaged config files and unfinished checkpoints of `run_dir` aside and returns the lines saying
    so (none for a run directory with a readable config file and a finished checkpoint only)."""
    run_dir = Path(run_dir)
    steps = list_steps(run_dir / "checkpoints")
    latest = steps[-1] if steps else None
    lines = [config_line(run_dir, latest), checkpoint_line(run_dir, latest, seed_dirs)]
    return [f"--resume {run_dir}: {line}" for line in lines if line]


def config_line(run_dir: Path, latest: Optional[int]) -> Optional[str]:
    """The damaged config files renamed, and the line saying where the settings come from instead."""
    damaged = damaged_config_files(run_dir)
    kept = []
    for path, _ in damaged:
        target = free_name(path, "damaged")
        os.rename(path, target)
        kept.append(target.name)
    left = config_files(run_dir)
    if left:
        source = f"the settings of {left[-1].name}"
    elif latest is not None:
        source = f"the settings of its newest checkpoint (env step {latest:,}), written to config.json again"
    else:
        source = "this resume's settings, written to config.json"
    if damaged:
        found = "; ".join(why for _, why in damaged)
        return f"{found}; the run goes on with {source}; kept as {', '.join(kept)}"
    if not left and latest is not None:
        return f"no config.json; the run goes on with {source}"
    return None


def checkpoint_line(run_dir: Path, latest: Optional[int], seed_dirs: Sequence[Path]) -> Optional[str]:
    """The unfinished checkpoints moved aside, and the line saying what the run does without them (or without
    any checkpoint)."""
    unfinished = unfinished_checkpoints(run_dir / "checkpoints")
    kept = None
    if unfinished:
        kept = free_name(run_dir / "checkpoints", "unfinished")
        kept.mkdir()
        for p in unfinished:
            os.rename(p, kept / p.name)
    if latest is not None:
        if not unfinished:
            return None
        return (f"{describe(unfinished)} unfinished (a save that was killed or ran out of disk space); the run goes on "
                f"from its newest finished checkpoint (env step {latest:,}); kept in {kept.name}/")
    found = (f"its only checkpoint{describe(unfinished, only=True)} unfinished (a save that was killed or ran out of "
             "disk space)") if unfinished else "no checkpoint"
    left = config_files(run_dir)
    does = "the run starts again from env step 0" + (f" with the settings of {left[-1].name}" if left else "")
    where = [f"the unfinished checkpoint kept in {kept.name}/"] if kept else []
    if any(logged_rows(d) for d in seed_dirs):
        where.append("its logged rows go to metrics.discarded.jsonl")
    return "; ".join([found, does] + where)


def describe(unfinished: List[Path], only: bool = False) -> str:
    names = ", ".join(f"checkpoints/{p.name}" for p in unfinished)
    if only:
        return f", {names}, is" if len(unfinished) == 1 else f"s, {names}, are"
    return f"{names} is" if len(unfinished) == 1 else f"{names} are"


def logged_rows(seed_dir: Path) -> bool:
    """Whether a seed's metrics.jsonl holds anything (what a start from env step 0 moves aside)."""
    path = Path(seed_dir) / "metrics.jsonl"
    return path.is_file() and path.stat().st_size > 0


__all__ = ["set_aside_for_resume", "config_line", "checkpoint_line", "logged_rows"]
