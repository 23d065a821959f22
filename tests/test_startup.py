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


def test_process_start_precedes_this_module():
    assert startup.CLOCK.t0 <= startup.IMPORTED_AT


def test_startup_benchmark_reads_the_phases_line():
    import startup as bench

    line = ("startup: 11.0 s from process start to the run (python 0.5, imports 3.5, env and program 6.0 "
            "[mujoco.mjx import 2.0, env constants 1.5], the rest 1.0)")
    m = bench.PHASES_LINE.match(line)
    assert m and float(m.group(1)) == 11.0
    assert bench.parse_phases(m.group(2)) == {"python": 0.5, "imports": 3.5, "env and program": 6.0,
                                              "env and program: mujoco.mjx import": 2.0,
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
