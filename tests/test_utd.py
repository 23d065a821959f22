"""Updates per env step as a grid axis (issue 34, item 1): the table, the cells it makes, its bad input, and the GPU
time estimate's rules (tqc_jax/experiments/utd.py, rates.py, grid.py), all with values worked out by hand."""

import dataclasses
import re
from pathlib import Path
from types import SimpleNamespace

import pytest

import tiny
from tqc_jax.config import ConfigError, LoopConfig, TQCConfig, TrainConfig
from tqc_jax.experiments import rates, utd
from tqc_jax.experiments.grid import GridConfig, cell_dir, cell_entry, cells, value_groups

ROOT = Path(__file__).resolve().parent.parent

BASE = tiny.GRID_BASE


def test_the_table_by_hand():
    # 128 envs, batch 1024; G = 1, 4, 16, 64 updates per vector step of 128 envs = 1/128 = 0.0078125 (labelled
    # 0.008), 4/128 = 0.03125 (0.03), 16/128 = 0.125, 64/128 = 0.5 updates per env step.
    assert {v: (s.num_envs, s.batch_size, s.grad_updates_per_step, s.learning_starts) for v, s in utd.TABLE.items()} == {
        0.008: (128, 1024, 1, None), 0.03: (128, 1024, 4, None), 0.125: (128, 1024, 16, None), 0.5: (128, 1024, 64, None)}
    assert [utd.TABLE[v].updates_per_env_step for v in (0.008, 0.03, 0.125, 0.5)] == [0.0078125, 0.03125, 0.125, 0.5]
    assert [utd.label(v) for v in utd.TABLE] == ["utd0.008", "utd0.03", "utd0.125", "utd0.5"]
    loop = utd.apply(BASE.loop, 0.125)
    assert (loop.num_envs, loop.batch_size, loop.grad_updates_per_step, loop.learning_starts) == (128, 1024, 16, 40)
    assert loop.total_steps == 200 and loop.eval_every == 100  # nothing else changes


def test_the_gpu_script_has_the_same_table():
    # benchmarks/gpu/gpu_utd_map.sh's case lines ("0.125) g=16 ;;") and its fixed 128 envs, batch 1024.
    script = (ROOT / "benchmarks" / "gpu" / "gpu_utd_map.sh").read_text()
    case = dict(re.findall(r"^\s*([0-9.]+)\) g=(\d+) ;;", script, re.M))
    assert {float(v): int(g) for v, g in case.items()} == {v: s.grad_updates_per_step for v, s in utd.TABLE.items()}
    assert "--num-envs 128" in script and "--loop.batch-size 1024" in script
    assert "tqc_jax/experiments/utd.py" in script


def test_utd_cells_labels_and_directories():
    g = GridConfig(env="toy_counting", algos=("tqc", "sac"), utd=(0.5, 0.008), out_dir=Path("/g"))
    got = cells(g, BASE)
    # value by value in the order given; main-first within each value
    assert [c.label for c in got] == ["tqc N=5 d=1 Nc=2 utd0.5", "sac utd0.5", "tqc N=5 d=1 Nc=2 utd0.008",
                                      "sac utd0.008"]
    assert [c.utd for c in got] == [0.5, 0.5, 0.008, 0.008]
    assert [c.cfg.loop.grad_updates_per_step for c in got] == [64, 64, 1, 1]
    assert {(c.cfg.loop.num_envs, c.cfg.loop.batch_size, c.cfg.loop.learning_starts) for c in got} == {(128, 1024, 40)}
    assert [cell_dir(g, c).name for c in got] == ["tqc_N=5_d=1_Nc=2_utd0.5", "sac_utd0.5", "tqc_N=5_d=1_Nc=2_utd0.008",
                                                  "sac_utd0.008"]
    # without --utd the cells are the preset's, unlabelled
    assert [c.label for c in cells(dataclasses.replace(g, utd=()), BASE)] == ["tqc N=5 d=1 Nc=2", "sac"]


def test_each_utd_value_is_its_own_program(tmp_path):
    # d differs only in a value (one vmapped program per --utd value, the preset's d = 1 first); the two --utd
    # values differ in shapes.
    g = GridConfig(env="toy_counting", algos=("tqc",), drop_per_critic=(0, 1), utd=(0.03, 0.125), vmap_values=True,
                   out_dir=tmp_path)
    groups = value_groups(g, cells(g, BASE))
    assert [[c.label for c in group] for group in groups] == [
        ["tqc N=5 d=1 Nc=2 utd0.03", "tqc N=5 d=0 Nc=2 utd0.03"], ["tqc N=5 d=1 Nc=2 utd0.125", "tqc N=5 d=0 Nc=2 utd0.125"]]


def test_bad_utd_values_are_one_line_naming_them(capsys):
    with pytest.raises(ConfigError, match=r"^--utd 0.25 is not in the updates-per-env-step table \(one of 0.008 0.03 "
                                          r"0.125 0.5; tqc_jax/experiments/utd.py\)$"):
        GridConfig(utd=(0.125, 0.25))
    with pytest.raises(ConfigError, match="--utd lists a value twice: 0.5 0.5"):
        GridConfig(utd=(0.5, 0.5))
    with pytest.raises(ConfigError, match="--num-envs 64 and --utd"):
        GridConfig(utd=(0.5,), num_envs=64)
    from tqc_jax.experiments.grid import main

    assert main(["--env", "ant", "--utd", "0.0078", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --utd 0.0078 is not in the updates-per-env-step table (one of 0.008 0.03 0.125 0.5; "
                   "tqc_jax/experiments/utd.py)"]


def test_a_results_entry_says_its_updates_per_env_step():
    g = GridConfig(env="toy_counting", algos=("sac",), utd=(0.125,), overestimation=False)
    cell = cells(g, BASE)[0]
    history = [[{"env_steps": 1024, "eval_return": 3.0, "wall_time": 5.0}],
               [{"env_steps": 1024, "eval_return": 5.0, "wall_time": 5.0}]]
    program = SimpleNamespace(loop=SimpleNamespace(main_metric="eval_return"), seeds=[0, 1])
    entry = cell_entry(cell, g, history, program, 9.0)
    assert entry["label"] == "sac utd0.125" and entry["utd"] == 0.125
    assert entry["loop"] == {"num_envs": 128, "batch_size": 1024, "grad_updates_per_step": 16, "learning_starts": 40}
    assert entry["final"]["mean"] == 4.0


def test_the_estimate_reproduces_the_measured_utd_cells():
    # ant at --utd 0.125, 5 seeds, 1M env steps = 1,011,200 (whole chunks of 100 x 128): TQC measured 206.7 s wall,
    # 48.1 s compile, so 1,011,200 / 158.6 = 6,375.8 env steps/s per run and 158.6 + 48.1 = 206.7 s again; SAC
    # 139.7 - 32.8 = 106.9 s + 32.8 = 139.7 s. No H100 rate at these sizes: unmeasured there.
    tqc = rates.estimate("t", "ant", "tqc", 5, 1_011_200, utd.TABLE[0.125].sizes)
    assert tqc.per_card["H200"].rate.per_run == pytest.approx(6375.79, abs=0.01)
    assert tqc.per_card["H200"].seconds == pytest.approx(158.6, abs=1e-9)  # float rounding of 1,011,200 / rate
    assert tqc.per_card["H200"].total_s == pytest.approx(206.7, abs=1e-9)
    assert tqc.per_card["H100"] is None
    sac = rates.estimate("s", "ant", "sac", 5, 1_011_200, utd.TABLE[0.125].sizes)
    assert sac.per_card["H200"].total_s == pytest.approx(139.7, abs=1e-9)
    # at --utd 0.008 on the H100 (2026-12-25): TQC 102.8 s wall, 34.8 s compile: 68.0 + 34.8 = 102.8 s again
    low = rates.estimate("t", "ant", "tqc", 5, 1_011_200, utd.TABLE[0.008].sizes)
    assert low.per_card["H100"].total_s == pytest.approx(102.8, abs=1e-9) and low.per_card["H200"] is None
    # at --utd 0.5 on the H200 (2026-12-25): TQC 504.9 s wall, 67.4 s compile: 437.5 + 67.4 = 504.9 s again
    high = rates.estimate("t", "ant", "tqc", 5, 1_011_200, utd.TABLE[0.5].sizes)
    assert high.per_card["H200"].total_s == pytest.approx(504.9, abs=1e-9) and high.per_card["H100"] is None
    # walker2d at --utd 0.5: nothing measured
    assert rates.estimate("w", "walker2d", "tqc", 5, 1_011_200, utd.TABLE[0.5].sizes).per_card == {
        "H100": None, "H200": None}
    lines = rates.describe([tqc, rates.estimate("u", "walker2d", "tqc", 5, 1_011_200, utd.TABLE[0.5].sizes)])
    assert ("  t: 5 runs x 1,011,200 env steps at 128 envs, batch 1024, G 16: H200 3.4 min (rate of 5 vmapped runs, "
            "compile 0.8 min of it)") in lines
    assert ("  u: 5 runs x 1,011,200 env steps at 128 envs, batch 1024, G 64: unmeasured (no rate for this task and "
            "algorithm at these sizes)") in lines
    assert "  total on H200: 3.4 min + 1 unmeasured program(s)" in lines


def test_vmapped_runs_are_cheaper_than_as_many_lone_runs():
    # Made-up rates at sizes S: a lone run at 1,000 env steps/s, and 4 vmapped runs at 500 each (2,000 in all) with
    # a 30 s compile. 10,000 env steps per run.
    s = utd.Sizes(8, 64, 2)
    lone = rates.Rate("e", "a", "X", s, 1, 1000.0, "lone")
    four = rates.Rate("e", "a", "X", s, 4, 500.0, "four", compile_s=30.0)
    # one rate of one run: 1 run 10 s; 7 vmapped runs 7 x 10,000 / (1.40 x 1,000) = 50 s (not 70 s)
    assert rates.training_seconds(lone, 1, 10_000) == 10.0
    assert rates.training_seconds(lone, 7, 10_000) == pytest.approx(50.0, rel=1e-12)
    # a rate of 4 runs: 4 runs 10,000 / 500 = 20 s; 2 runs no faster each (20 s); 8 runs share 2,000/s: 40 s
    assert [rates.training_seconds(four, r, 10_000) for r in (4, 2, 8)] == [20.0, 20.0, 40.0]
    # the nearest run count is used: for 3 runs 4 (1 away, against 2 for the lone run); for 2 runs the lone one
    # (1 away, against 2)
    both = (lone, four)
    assert rates.find_rate("e", "a", "X", s, 3, both) is four and rates.find_rate("e", "a", "X", s, 2, both) is lone
    assert rates.find_rate("e", "a", "X", utd.Sizes(8, 64, 4), 3, both) is None
    e = rates.estimate("p", "e", "a", 8, 10_000, s, both)
    assert e.per_card["X"].seconds == 40.0 and e.per_card["X"].total_s == 70.0  # + the measured compile
    # ties go to the larger run count: 3 runs, rates of 1 and 5 runs (both 2 away)
    five = dataclasses.replace(four, runs=5)
    assert rates.find_rate("e", "a", "X", s, 3, (lone, five)) is five


def test_the_vmap_gain_is_the_documented_measurement():
    # docs/EXPERIMENTS.md: 5 ant TQC seeds vmapped at 26,189 env steps/s each (compile included) against one
    # run's 93,688 (rates.RATES): 130,945 / 93,688 = 1.398 -> 1.40.
    lone = rates.find_rate("ant", "tqc", "H200", rates.PRESET, 1)
    assert lone.runs == 1 and lone.per_run == 93_688
    assert round(5 * 26_189 / lone.per_run, 2) == rates.VMAP_GAIN == 1.40
    assert "26,189" in (ROOT / "docs" / "EXPERIMENTS.md").read_text()


def test_rates_are_per_physics():
    # hopper at --utd 0.125 is measured with the default physics only: --physics cheap is unmeasured there.
    sizes = utd.TABLE[0.125].sizes
    assert rates.estimate("h", "hopper", "tqc", 5, 1_011_200, sizes).per_card["H200"] is not None
    cheap = rates.estimate("h", "hopper", "tqc", 5, 1_011_200, sizes, physics="cheap")
    assert cheap.per_card == {"H100": None, "H200": None}
    assert ("  h: 5 runs x 1,011,200 env steps at 128 envs, batch 1024, G 16, physics cheap: unmeasured (no rate for "
            "this task and algorithm at these sizes)") in rates.describe([cheap])
