"""docs/BENCHMARKS.md's generated tables (`tqc_jax.analysis.tables_benchmarks`): every spec targets that file and
builds from the committed files, each renderer of `tqc_jax.analysis.bench_render` on a tiny input worked out by hand,
and the recorded rate table agrees with the rates the grid's estimate uses. Plain JSON and text: no JAX."""

import json
from pathlib import Path

import pytest

from tqc_jax.analysis import bench_render as br
from tqc_jax.analysis import tables_benchmarks
from tqc_jax.analysis.tables import Table, build

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("spec", tables_benchmarks.TABLES, ids=lambda s: s["name"])
def test_every_spec_targets_benchmarks_md_and_builds(spec):
    assert spec["target"] == "docs/BENCHMARKS.md"
    assert build(ROOT, Table(**spec)).strip()  # sources read, validated, citations of files that exist


def test_descriptive_tables_are_in_benchmarks_md():
    text = (ROOT / "docs" / "BENCHMARKS.md").read_text(encoding="utf-8").splitlines()
    for target, header in tables_benchmarks.DESCRIPTIVE:
        assert target == "docs/BENCHMARKS.md" and header in text


def test_rate_and_millions_by_hand():
    # 100 and above: no decimals with separators; below: one decimal (99.96 rounds up to 100 -> no decimals).
    assert [br.rate(x) for x in (2903.13, 918.49, 99.96, 47.108, 2.79)] == ["2,903", "918", "100", "47.1", "2.8"]
    # Three significant digits: 301.07e6 -> 301M, 92.518e6 -> 92.5M, 21.04e6 -> 21.0M (the zero kept), 9.876e6 -> 9.88M.
    assert [br.millions(x) for x in (301.07e6, 92.518e6, 21.04e6, 9.876e6)] == ["301M", "92.5M", "21.0M", "9.88M"]


CORE = {
    "args": {"envs": ["ant"], "num_envs": [256, 1024]},
    "updates": [{"batch": 256, "updates_per_s": 2903.13, "compile_s": 0.53},
                {"batch": 4096, "updates_per_s": 47.108, "compile_s": 6.74}],
    "loop": [{"env": "ant", "num_envs": 256, "loop": {"env_steps_per_s": 27958.8, "compile_s": 28.77},
              "env_only": {"env_steps_per_s": 120473.9}, "update_only": {"updates_per_s": 923.29},
              "loop_over_ideal": 1.17837}],
}


def test_core_updates_by_hand():
    md = br.core_updates("docs/results/core.json", "docs", "compile")({"docs/results/core.json": CORE})
    assert md.splitlines() == ["| batch | updates/s | compile |", "|---|---|---|", "| 256 | 2,903 | 0.5 s |",
                               "| 4096 | 47.1 | 6.7 s |", "", "Generated from [core.json](results/core.json)."]


def test_core_loop_by_hand_a_pair_without_a_result_is_not_measured():
    md = br.core_loop("docs/results/core.json", "docs", "loop compile")({"docs/results/core.json": CORE})
    # 28.77 s -> "29 s"; 1.17837 -> 1.18; ant at 1024 envs is in the arguments but not in the results.
    assert md.splitlines()[2:4] == ["| ant | 256 | 27,959 | 120,474 | 923 | 1.18 | 29 s |",
                                    "| ant | 1024 | not measured (no result in the file) |  |  |  |  |"]


def test_point_maze_by_hand():
    data = {"args": {"mazes": ["UMaze", "Large"], "num_envs": [1024, 4096]},
            "results": [dict(kind="env", maze="UMaze", physics="analytic", num_envs=1024, steps_per_s=23.307e6),
                        dict(kind="env", maze="UMaze", physics="mjx", num_envs=4096, steps_per_s=1e6),
                        dict(kind="env", maze="UMaze", physics="analytic", num_envs=4096, steps_per_s=301.07e6)]}
    md = br.point_maze("docs/results/pm.json", "docs")({"docs/results/pm.json": data})
    # The mjx row is not the analytic table's; Large has no result at all, so no row.
    assert md.splitlines()[:3] == ["| map | 1024 envs | 4096 envs |", "|---|---|---|", "| UMaze | 23.3M | 301M |"]
    assert md.splitlines()[3:] == ["", "Env steps/s (M: millions). Generated from [pm.json](results/pm.json)."]


def test_fetch_env_by_hand():
    data = {"results": [{"task": "Push", "num_envs": 64,
                         "env": {"steps_per_s": 105.34, "compile_s": 102.64},
                         "mjx_step": {"env_step_equivalent_per_s": 172.38, "compile_s": 44.09}}]}
    files = {"docs/results/a.json": data, "docs/results/b.json": {"results": []}}
    md = br.fetch_env(["docs/results/a.json", "docs/results/b.json"], "docs", 0)(files)
    # 105.34 / 172.38 = 0.6111 -> 0.61; compiles with no decimals: 103 s / 44 s.
    assert md.splitlines()[2] == "| Push | 64 | 105 | 172 | 0.61 | 103 s / 44 s |"
    assert md.splitlines()[-1] == "Generated from [a.json](results/a.json), [b.json](results/b.json)."
    one_decimal = br.fetch_env(["docs/results/a.json"], "docs", 1)(files)
    assert one_decimal.splitlines()[2].endswith("| 102.6 s / 44.1 s |")


def test_truncation_mask_by_hand():
    rows = [{"batch": 256, "variant": "slice", "updates_per_s": 4.406, "time_vs_slice": 1.0},
            {"batch": 256, "variant": "mask", "updates_per_s": 5.025, "time_vs_slice": 0.87687},
            {"batch": 256, "variant": "mask_vmap5", "updates_per_s": 5.238, "time_vs_slice": 0.84129}]
    md = br.truncation_mask("docs/results/m.json", "docs")({"docs/results/m.json": {"rows": rows}})
    assert md.splitlines()[2] == "| 256 | 4.4 | 5.0 | 0.88 | 0.84 |"


def test_compile_g_by_hand():
    row = {"grad_updates_per_step": 8, "stablehlo_ops": 4759, "stablehlo_whiles": 14, "hlo_instructions": 12262,
           "hlo_fusions": 548, "hlo_whiles": 33, "hlo_trip_counts": [5, 8, None], "g_scan_while_kept": True,
           "compile_seconds": 40.423}
    gone = dict(row, grad_updates_per_step=32, hlo_trip_counts=[5, 5], g_scan_while_kept=False, compile_seconds=38.16)
    md = br.compile_g("docs/results/g.json", "docs")({"docs/results/g.json": {"rows": [row, gone]}})
    assert md.splitlines()[2:4] == ["| 8 | 4,759 (14) | 12,262 | 548 | 33 | kept (8) | 40.4 |",
                                    "| 32 | 4,759 (14) | 12,262 | 548 | 33 | not found | 38.2 |"]


def test_compile_cache_by_hand():
    runs = [("docs/results/c.json", "docs/results/c.log"), ("docs/results/w.json", "docs/results/w.log")]
    summary = {"call": "cold cache", "compile_chunk_s": {"mean": 118.764}, "compile_evaluate_s": {"mean": 92.586}}
    files = {"docs/results/c.json": summary, "docs/results/w.json": dict(summary, call="warm cache"),
             "docs/results/c.log": "x\nfirst chunk done 155.6 s after the run started\n",
             "docs/results/w.log": "no such line\n"}
    md = br.compile_cache(runs, "docs")(files)
    assert md.splitlines()[2:4] == ["| cold cache | 118.8 s | 92.6 s | 155.6 s |",
                                    "| warm cache | 118.8 s | 92.6 s | not in the log |"]


def test_the_recorded_grid_rates_are_the_estimates_rates():
    # The record is what docs/BENCHMARKS.md shows; tqc_jax.experiments.rates.RATES is what the estimate computes with.
    from tqc_jax.experiments.rates import RATES

    record = json.loads((ROOT / "docs/results/records/bench_grid_rates.json").read_text(encoding="utf-8"))
    measured = [r for r in record["rows"] if r[5] != "unmeasured"]
    assert len(measured) == len(RATES)
    for row, rate in zip(measured, RATES):
        task, algo, card, _, runs, per_run, compile_s, _ = row
        assert (task, algo, card, int(runs)) == (rate.env, rate.algo, rate.card, rate.runs)
        assert int(per_run.split(" = ")[0].replace(",", "")) == round(rate.per_run)
        assert (float(compile_s) if compile_s else None) == rate.compile_s
