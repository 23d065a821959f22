"""Startup (issue 29): the phase clock the run's start lines print (`tqc_platform.startup`) and the parsing
helpers of the startup and HLO benchmarks. The Fetch envs' setup state, which no longer compiles anything, is
tests/test_fetch_positions.py's.

Times here are set by hand (no test depends on how fast anything runs)."""

import json
import sys
from pathlib import Path

import pytest

from tqc_platform import startup

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


# ------------------------------------------------------------------------------------------- the clock
def test_clock_phases_and_spans_by_hand():
    clock = startup.StartupClock(100.0, python_at=100.5)
    clock.mark("imports", at=104.0)
    clock.span("mujoco.mjx import", 105.0, 2.0)  # inside the next phase
    clock.mark("env and program", at=110.0)
    phases = clock.phases(until=111.0)
    assert [(p, round(s, 6)) for p, s, _ in phases] == [("python", 0.5), ("imports", 3.5), ("env and program", 6.0),
                                                         ("the rest", 1.0)]
    assert phases[2][2] == [("mujoco.mjx import", 2.0)] and phases[1][2] == []
    assert clock.total(until=111.0) == pytest.approx(11.0)
    assert clock.line(until=111.0) == ("startup: 11.0 s from process start to the run (python 0.5, imports 3.5, "
                                       "env and program 6.0 [mujoco.mjx import 2.0], the rest 1.0)")


def test_clock_reports_once_per_process():
    clock = startup.StartupClock(0.0)
    clock.mark("imports", at=1.0)
    assert clock.report().startswith("startup: ")
    assert clock.report() is None  # a second run in the same process did not start with it


def test_nested_spans_count_their_own_time(monkeypatch):
    """A span opened inside another (and a `span` call inside it, e.g. a compile) is taken off the outer one's
    time, so a phase's spans never add up to more than the phase."""
    clock = startup.StartupClock(100.0)
    now = iter([101.0, 102.0, 104.5, 106.0])  # outer opens, inner opens, inner closes, outer closes
    monkeypatch.setattr(startup.time, "time", lambda: next(now))
    with startup.timed_span("env build", clock):
        with startup.timed_span("MJX model", clock):
            clock.span("XLA compile", 103.0, 0.5)  # inside the inner span
    clock.mark("env and program", at=107.0)
    (_, seconds, inside), = clock.phases()
    assert seconds == 7.0 and clock.open == []
    # the outer 5.0 s less the inner 2.5; the inner 2.5 less the compile: 5.0 s in all, no overlap
    assert inside == [("env build", 2.5), ("MJX model", 2.0), ("XLA compile", 0.5)]


def test_spans_of_one_label_are_summed_with_their_count():
    clock = startup.StartupClock(0.0)
    for start in (1.0, 2.0, 3.0):
        clock.span("XLA compile", start, 0.25)
    clock.span("env build", 1.5, 1.0)
    clock.mark("env and program", at=5.0)
    assert clock.phases()[0][2] == [("XLA compile x3", 0.75), ("env build", 1.0)]
    assert clock.line() == "startup: 5.0 s from process start to the run (env and program 5.0 [XLA compile x3 0.8, env build 1.0])"


def test_compile_events_are_spans_until_the_report(monkeypatch):
    """`on_jax_event` (the `jax.monitoring` listener `watch_compiles` registers) keeps JAX's backend compiles
    only, and none after the start lines (the run's own compiles are not startup)."""
    clock = startup.StartupClock(0.0)
    monkeypatch.setattr(startup.time, "time", lambda: 10.0)
    startup.on_jax_event(startup.COMPILE_EVENT, 0.5, clock=clock)
    startup.on_jax_event("/jax/core/compile/jaxpr_trace_duration", 0.1, clock=clock)  # tracing: not a compile
    assert clock.spans == [("XLA compile", 9.5, 0.5)]
    clock.report()
    startup.on_jax_event(startup.COMPILE_EVENT, 2.0, clock=clock)
    assert len(clock.spans) == 1


def test_watch_compiles_sees_an_eager_op():
    """Registered once (idempotent), the listener sees a real compile: a fresh eager op's program."""
    import jax.numpy as jnp
    from jax._src import monitoring  # the public module has no getter

    ours = not startup._watching  # registered here: unregistered at the end (a CLI run in this process keeps its own)
    try:
        startup.watch_compiles()
        startup.watch_compiles()
        assert sum(f is startup.on_jax_event for f in monitoring.get_event_duration_listeners()) == 1
        before = len(startup.CLOCK.spans)
        jnp.full((3, 1, 7), 7, jnp.int16) + jnp.int16(1)  # shapes and dtype no other test compiles
        if not startup.CLOCK.reported:  # no run in this process has printed its start lines yet
            assert any(label == startup.COMPILE_LABEL for label, _, _ in startup.CLOCK.spans[before:])
    finally:
        if ours:
            monitoring.unregister_event_duration_listener(startup.on_jax_event)
            startup._watching = False


def test_process_start_precedes_this_module():
    assert startup.CLOCK.t0 <= startup.IMPORTED_AT


def test_startup_benchmark_reads_the_phases_line():
    import startup as bench

    line = ("startup: 11.0 s from process start to the run (python 0.5, imports 3.5, env and program 6.0 "
            "[mujoco.mjx import 2.0, env build 0.4, XLA compile x6 0.1, env constants 1.5], the rest 1.0)")
    m = bench.PHASES_LINE.match(line)
    assert m and float(m.group(1)) == 11.0
    assert bench.parse_phases(m.group(2)) == {"python": 0.5, "imports": 3.5, "env and program": 6.0,
                                              "env and program: mujoco.mjx import": 2.0,
                                              "env and program: env build": 0.4,
                                              "env and program: XLA compile x6": 0.1,
                                              "env and program: env constants": 1.5, "the rest": 1.0}
    assert bench.START_LINE.match("tqc-jax tqc on FetchPush | device: gpu x1 (NVIDIA H200)")
    assert not bench.START_LINE.match("compilation cache: /tmp/x")


# ------------------------------------------------------------------------------- HLO and table helpers
def test_dump_hlo_parses_instructions_by_hand():
    import dump_hlo

    text = "\n".join([
        "HloModule jit_chunk",
        "%body.1 (p: (s32[], f32[4])) -> (s32[], f32[4]) {",
        "  %p = (s32[], f32[4]{0}) parameter(0)",
        "  ROOT %t = (s32[], /*index=1*/f32[4]{0}) tuple(%a, %b)",
        "}",
        "ENTRY %main.2 (x: f32[8,64,2]) -> f32[512,2] {",
        '  %w = (s32[], (f32[4]{0}, u32[2]{0})) while(%t0), condition=%c, body=%body.1, '
        'backend_config={"known_trip_count":{"n":"8"},"known_init_step":{"init":"0","step":"1"}}',
        "  %g = f32[512,2]{1,0} gather(%x, %i), offset_dims={1}",
        "  %f = f32[8,64]{1,0} fusion(%x), kind=kLoop, calls=%fc",
        "  ROOT %s = f32[512,2]{1,0} scatter(%g, %i, %u), to_apply=%add",
        "}",
    ])
    a = dump_hlo.analyze_hlo(text)
    assert a["instructions"] == 6 and a["computations"] == 2
    assert a["whiles"] == 1 and a["trip_counts"] == [8]
    assert a["fusions"] == 1 and a["gathers"] == 1 and a["scatters"] == 1
    assert [(op, n) for op, _, n in a["gather_shapes"]] == [("gather", 1024), ("scatter", 1024)]
    assert dump_hlo.elements("(f32[8,4096,31]{2,1,0}, s32[])") == 8 * 4096 * 31


def test_time_to_solve_table_and_phase_seconds():
    import time_to_solve

    row = {"train_args": ["--loop.grad-updates-per-step", "32"], "reached": True, "env_steps_to_threshold": 1024000,
           "seconds_to_threshold": 219.5, "startup_seconds": 35.0, "compile_seconds": 94.9, "final_value": 0.988,
           "card": "NVIDIA H200", "date": "2026-12-21T22:50:00", "git_rev": "b8fc436"}
    assert time_to_solve.phase_seconds(row) == pytest.approx({"startup": 35.0, "compile": 94.9, "training": 89.6})
    md = time_to_solve.table([row, {"train_args": [], "reached": False, "card": "cpu"}])
    assert "| --loop.grad-updates-per-step 32 | yes | 1,024,000 | 219.5 | 35.0 | 94.9 | 89.6 | 0.988 |" in md
    assert "| preset | no | - | - | - | - | - | - | cpu |" in md
    json.dumps(row)
