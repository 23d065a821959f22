"""Where a process's time goes before its training run starts: `CLOCK`, one `StartupClock` per process.

The clock counts from the process's start (Linux ``/proc``: interpreter start-up included; elsewhere from
the first import of this module). Code on the way to a run marks the end of each phase (`mark`) and
times the pieces worth naming inside them (`span`); the run prints `CLOCK.report()` once among its start
lines, e.g.

    startup: 31.4 s from process start to the run (python 0.7, imports 6.1, arguments 0.6, backend 1.2,
    env and program 22.8 [mujoco.mjx import 3.1, env constants 16.2])

Phases (marked by `tqc_jax.cli.main` and `tqc_jax.run.training_run`): ``imports`` (everything up to the
argument parsing), ``arguments`` (the preset and tyro, the compile cache), ``backend`` (JAX's first device
lookup: the accelerator's start), ``env and program`` (the env, its MJX model and constants, the agent,
the buffer plan). A phase not marked (a script that calls `train_spec` itself) folds into the next one.
Spans: ``mujoco.mjx import`` (`tqc_platform.import_mjx`), ``env constants`` (the Fetch envs' setup state,
`envs.fetch.env`: C MuJoCo on the host since issue 35, ~0.0 s). Below
`envs` and `tqc_jax` (it imports neither, nor JAX); `benchmarks/startup.py` measures the same span from
outside the process.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import List, Optional, Tuple

IMPORTED_AT = time.time()


def process_start_time() -> float:
    """This process's start as a Unix time (Linux /proc), else the time this module was first imported."""
    try:
        ticks = os.sysconf("SC_CLK_TCK")
        stat = Path("/proc/self/stat").read_text()
        start_ticks = int(stat[stat.rindex(")") + 2:].split()[19])
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime"))
        return btime + start_ticks / ticks
    except Exception:  # noqa: BLE001 - not Linux
        return IMPORTED_AT


class StartupClock:
    """Phase ends (`mark`) and named spans inside them (`span`), from `t0` (a Unix time)."""

    def __init__(self, t0: float, python_at: Optional[float] = None):
        self.t0 = t0
        self.marks: List[Tuple[str, float]] = [] if python_at is None else [("python", python_at)]
        self.spans: List[Tuple[str, float, float]] = []  # (label, start, seconds)
        self.reported = False

    def mark(self, phase: str, at: Optional[float] = None) -> None:
        """`phase` ended now (or at `at`): it spans from the previous mark (or the process start) to here."""
        self.marks.append((phase, time.time() if at is None else at))

    def span(self, label: str, start: float, seconds: float) -> None:
        """A named piece of a phase: `seconds` from `start` (a Unix time), listed inside the phase it ends in."""
        self.spans.append((label, start, seconds))

    def phases(self, until: Optional[float] = None) -> List[Tuple[str, float, List[Tuple[str, float]]]]:
        """(phase, seconds, [(span, seconds), ...]) per phase, in order; `until`: the end of a last,
        unmarked phase ("the rest")."""
        ends = list(self.marks) + ([("the rest", until)] if until is not None else [])
        out, prev = [], self.t0
        for phase, end in ends:
            inside = [(label, s) for label, start, s in self.spans if prev <= start < end]
            out.append((phase, end - prev, inside))
            prev = end
        return out

    def total(self, until: Optional[float] = None) -> float:
        end = until if until is not None else (self.marks[-1][1] if self.marks else time.time())
        return end - self.t0

    def line(self, until: Optional[float] = None) -> str:
        """One line: the total and every phase with its spans."""
        parts = []
        for phase, seconds, inside in self.phases(until):
            extra = f" [{', '.join(f'{label} {s:.1f}' for label, s in inside)}]" if inside else ""
            parts.append(f"{phase} {seconds:.1f}{extra}")
        return f"startup: {self.total(until):.1f} s from process start to the run ({', '.join(parts)})"

    def report(self) -> Optional[str]:
        """`line()` up to now, the first time it is asked for in this process; None afterwards (a second
        run in the same process, e.g. a grid's next cell, did not start with the process)."""
        if self.reported:
            return None
        self.reported = True
        return self.line(until=time.time())


CLOCK = StartupClock(process_start_time(), python_at=IMPORTED_AT)


class timed_span:
    """``with timed_span("env constants"):`` adds a span of the block's duration to `CLOCK`."""

    def __init__(self, label: str):
        self.label = label

    def __enter__(self):
        self.start = time.time()
        return self

    def __exit__(self, *exc):
        CLOCK.span(self.label, self.start, time.time() - self.start)
        return False


__all__ = ["CLOCK", "StartupClock", "process_start_time", "timed_span"]
