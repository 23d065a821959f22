"""Where a process's time goes before its training run starts: `CLOCK`, one `StartupClock` per process.

The clock counts from the process's start (Linux ``/proc``: interpreter start-up included; elsewhere from
the first import of this module). Code on the way to a run marks the end of each phase (`mark`) and
times the pieces worth naming inside them (`timed_span`, `span`); the run prints `CLOCK.report()` once among
its start lines, e.g. (a cold FetchPush start on the 2-core CPU)

    startup: 8.6 s from process start to the run (python 1.0, imports 2.1, backend 0.0, arguments 0.2,
    env and program 5.2 [mujoco.mjx import 3.8, env build 0.3, MJX model 0.2, XLA compile x6 0.1,
    env shapes 0.3, env constants 0.0, agent 0.0, buffer plan 0.0, logging sinks 0.5], the rest 0.0)

Phases (marked by `tqc_jax.cli.main` and `tqc_jax.run.training_run`): ``imports`` (everything up to the
argument parsing), ``arguments`` (the preset and tyro, the compile cache), ``backend`` (JAX's first device
lookup: the accelerator's start), ``env and program`` (the env, its MJX model and constants, the agent,
the buffer plan). A phase not marked (a script that calls `train_spec` itself) folds into the next one.

Spans, each its own time only (a span inside another is taken off the outer one's; spans of one label in a
phase are summed, ``label xN`` where there are N): ``mujoco.mjx import`` (`tqc_platform.import_mjx`), ``env
build`` (`envs.make`'s factory call after the env module's import: the Fetch model edits, C MuJoCo's
``_env_setup``, the physics step's set-up), ``MJX model`` (the Fetch envs' ``put_model`` / ``make_data``, on the
host's CPU device, and their transfer to the default device: `envs.fetch.env.device_model_and_data`), ``XLA
compile`` (every XLA compile before the start lines, from JAX's compile events: `watch_compiles`, which the CLI
turns on; an eager JAX op compiles a program of its own, 0.1-1 s each on a GPU, ~10 ms on XLA:CPU), ``env
shapes`` (`Loop`'s ``eval_shape`` of the env's reset), ``env constants`` (the Fetch envs' setup state,
`envs.fetch.env`: C MuJoCo on the host since issue 35, ~0.0 s), ``agent`` (the agent object; its parameters
are made in the run's ``init`` program, after the start lines), ``buffer plan`` (`tqc_jax.data.buffer.plan`
and the replay functions; nothing allocated), ``logging sinks`` (`check_sinks`: tensorboardX's import). Below
`envs` and `tqc_jax` (it imports neither, nor JAX: `watch_compiles` imports ``jax.monitoring`` when called);
`benchmarks/startup.py` measures the same span from outside the process and lists the phases' medians.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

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
    """Phase ends (`mark`) and named spans inside them (`span`), from `t0` (a Unix time).

    Spans opened with `timed_span` nest: each counts its own time only, less that of the spans (and `span`
    calls, e.g. the XLA compiles) inside it, so a phase's spans never add up to more than the phase."""

    def __init__(self, t0: float, python_at: Optional[float] = None):
        self.t0 = t0
        self.marks: List[Tuple[str, float]] = [] if python_at is None else [("python", python_at)]
        self.spans: List[Tuple[str, float, float]] = []  # (label, start, seconds)
        self.open: List[List[float]] = []  # per open `timed_span`, innermost last: [seconds of its inner spans]
        self.reported = False

    def mark(self, phase: str, at: Optional[float] = None) -> None:
        """`phase` ended now (or at `at`): it spans from the previous mark (or the process start) to here."""
        self.marks.append((phase, time.time() if at is None else at))

    def span(self, label: str, start: float, seconds: float) -> None:
        """A named piece of a phase: `seconds` from `start` (a Unix time), listed inside the phase it ends in
        (and taken off the time of the innermost open `timed_span`)."""
        self.spans.append((label, start, seconds))
        if self.open:
            self.open[-1][0] += seconds

    def phases(self, until: Optional[float] = None) -> List[Tuple[str, float, List[Tuple[str, float]]]]:
        """(phase, seconds, [(span, seconds), ...]) per phase, in order; `until`: the end of a last,
        unmarked phase ("the rest"). Spans of one label in a phase are summed, in the order of their first
        start; where there are several, the label says how many ("XLA compile x8")."""
        ends = list(self.marks) + ([("the rest", until)] if until is not None else [])
        out, prev = [], self.t0
        for phase, end in ends:
            sums: Dict[str, List[float]] = {}
            for label, start, s in sorted(self.spans, key=lambda sp: sp[1]):
                if prev <= start < end:
                    total = sums.setdefault(label, [0.0, 0])
                    total[0] += s
                    total[1] += 1
            inside = [(label if n == 1 else f"{label} x{n}", s) for label, (s, n) in sums.items()]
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
    """``with timed_span("env build"):`` adds a span of the block's own duration to `CLOCK` (that of the
    spans inside it taken off)."""

    def __init__(self, label: str, clock: Optional[StartupClock] = None):
        self.label = label
        self.clock = clock

    def __enter__(self):
        clock = self.clock or CLOCK
        clock.open.append([0.0])
        self.start = time.time()
        return self

    def __exit__(self, *exc):
        clock = self.clock or CLOCK
        seconds = time.time() - self.start
        inner = clock.open.pop()[0]
        clock.span(self.label, self.start, seconds - inner)  # its own time; all of it off its parent's
        if clock.open:
            clock.open[-1][0] += inner
        return False


# JAX's event for one XLA compile of one program (jax._src.dispatch.BACKEND_COMPILE_EVENT), the time XLA took.
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
COMPILE_LABEL = "XLA compile"


def on_jax_event(event: str, seconds: float, clock: Optional[StartupClock] = None, **_) -> None:
    """A `jax.monitoring` duration listener: each XLA compile before the run's start lines is a span
    `COMPILE_LABEL` (an eager JAX op compiles a program of its own: 0.1-1 s each on a GPU)."""
    clock = clock or CLOCK
    if event == COMPILE_EVENT and not clock.reported:
        clock.span(COMPILE_LABEL, time.time() - seconds, seconds)


def watch_compiles() -> None:
    """Lists every XLA compile before the start lines in the startup line (`on_jax_event`). Imports
    `jax.monitoring` (the only function here that touches JAX); idempotent."""
    global _watching
    if not _watching:
        from jax import monitoring

        monitoring.register_event_duration_secs_listener(on_jax_event)
        _watching = True


_watching = False


__all__ = ["CLOCK", "COMPILE_EVENT", "StartupClock", "on_jax_event", "process_start_time", "timed_span",
           "watch_compiles"]
