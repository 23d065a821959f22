"""The tables of the env and reference documents (`tqc_jax.analysis.tables_envs`): each renderer on a tiny input
worked out by hand, every spec builds from the committed files, and every descriptive entry names a table that is
there. Plain JSON and text: no JAX."""

from pathlib import Path

import pytest

from tqc_jax.analysis import tables, tables_envs as te

ROOT = Path(__file__).resolve().parent.parent


def body(markdown):
    """The table rows of a rendered block (header and separator dropped), and its last line (the citation)."""
    lines = markdown.splitlines()
    return [line for line in lines[2:] if line.strip().startswith("|")], lines[-1]


# ------------------------------------------------------------------------------------ number formats
@pytest.mark.parametrize("x, sci, small, sig3", [
    (0.0, "0", "0", "0"),
    (2.9e-5, "2.9e-5", "2.9e-5", "2.9e-5"),        # below 0.001: exponent form everywhere
    (0.0010000001, "1.0e-3", "1.0e-3", "0.00100"),
    (0.03346, "3.3e-2", "3.3e-2", "0.0335"),
    (0.3956, "4.0e-1", "0.40", "0.396"),           # from 0.1 on `small` gives two decimals
    (1.0338, "1.0e0", "1.03", "1.03"),
    (0.7, "7.0e-1", "0.70", "0.700"),              # trailing zeros kept
    (0.9995, "1.0e0", "1.00", "1.00"),             # rounding up to the next power of ten
])
def test_number_formats(x, sci, small, sig3):
    assert (te.sci(x), te.small(x), te.sig3(x)) == (sci, small, sig3)


# ------------------------------------------------------------------------------------ ENV_FETCH.md
def run(grip, success, obj=None, obj_max=None):
    r = {"grip_final_err_median": grip, "success": success}
    if obj is not None:
        r.update(obj_final_err_median=obj, obj_final_err_max=obj_max)
    return r


def test_fidelity_c_rows_by_hand():
    tasks = {
        "Reach": {"scripted": {"original": run(0.0, 1.0), "edited-100": run(1.4e-8, 1.0), "edited": run(1.4e-8, 1.0)}},
        "Push": {"random": {"original": run(0.0, 0.03125, 0.0, 0.0), "edited-100": run(2.9e-5, 0.03125, 0.0, 0.425),
                            "edited": run(4.3e-5, 0.03125, 0.0, 0.43),
                            "original+1mm": run(0.0, 0.03125, 0.001, 0.3956)},
                 "scripted": {"original": run(0.0, 0.4375, 0.0, 0.0), "edited-100": run(6.6e-4, 0.40625, 0.0015, 0.07),
                              "edited": run(0.018, 0.234375, 0.3346, 0.5),
                              "original+1mm": run(0.0096, 0.42, 0.0173, 0.67)}}}
    md = te.render_fidelity_c({te.FIDELITY_C: {"tasks": tasks}},
                              rows=[("Reach", "scripted"), ("Push", "random"), ("Push", "scripted")])
    rows, cite = body(md)
    # A random row gives the object's maximum (its median is 0); 0.425 -> 0.42 (two decimals from 0.1 on);
    # 0.4375 -> 0.44, 0.40625 -> 0.41, 0.234375 -> 0.23; no object or no shifted run: "–".
    assert rows == [
        "| Reach | scripted | 1.4e-8 / – m | 1.4e-8 / – m | – | 1.00 / 1.00 / 1.00 |",
        "| Push | random | 2.9e-5 / 0 (max 0.42) m | 4.3e-5 / 0 (max 0.43) m | 1.0e-3 (max 0.40) m | 0.03 / 0.03 / 0.03 |",
        "| Push | scripted | 6.6e-4 / 1.5e-3 m | 1.8e-2 / 0.33 m | 1.7e-2 m | 0.44 / 0.41 / 0.23 |",
    ]
    assert cite == "Generated from [fidelity_c.json](results/fetch/fidelity_c.json)."


def test_mjx_ablation_tables_by_hand():
    keys = ("grip_err_after_1_step_median", "grip_err_after_10_steps_median", "grip_err_final_median", "grip_err_max")
    data = {"reach_jdotv": {"ours (with J̇v)": dict(zip(keys, (4.66e-5, 1.15e-5, 2.05e-5, 9.4e-3))),
                            "plain mjx.step": dict(zip(keys, (2.69e-4, 2.77e-3, 1.42e-2, 2.049e-2)))},
            "push_iterations": {"4/8": {"obj_final_err_median": 0.03348, "obj_final_err_max": 0.5951,
                                        "success_ours": 0.4375, "success_original": 0.5625},
                                "8/8": {"obj_final_err_median": 0.02, "obj_final_err_max": 0.085,
                                        "success_ours": 0.5, "success_original": 0.5625}}}
    rows, cite = body(te.render_jdotv({te.MJX_ABLATION: data}))
    assert rows == ["| ours (`mjx.step` + J̇v) | 4.7e-5 m | 1.2e-5 m | 2.1e-5 m | 9.4e-3 m |",
                    "| plain `mjx.step` | 2.7e-4 m | 2.8e-3 m | 1.4e-2 m | 2.0e-2 m |"]
    assert cite.endswith("(results/fetch/mjx_ablation_cpu.json) (`reach_jdotv`).")
    rows, _ = body(te.render_push_iterations({te.MJX_ABLATION: data}))
    # metres to cm: median two decimals, max one; an unnamed setting is its key with spaces
    assert rows == ["| 4 / 8 (default) | 3.35 cm | 59.5 cm | 0.44 / 0.56 |", "| 8 / 8 | 2.00 cm | 8.5 cm | 0.50 / 0.56 |"]


def test_reset_cost_by_hand():
    def variant(reset, batched, step, compile_s):
        return {"reset": {"ops": reset}, "batched_reset": {"ops": batched, "compile_s": compile_s},
                "vector_step": {"ops": step}}
    data = {"results": [{"task": "Slide", "num_envs": 256,
                         "variants": {"full": variant(10311, 11504, 47102, 52.612), "cheap": variant(1708, 1918, 38755, 11.326)}}]}
    rows, cite = body(te.render_reset({te.RESET: data}))
    # 10311 / 1708 = 6.04; 47102 - 38755 = 8347; 52.612 / 11.326 = 4.645 -> 4.6 (the ratio of the unrounded times)
    assert rows == ["| Slide | 10,311 → 1,708 (×6.0) | 11,504 → 1,918 | 47,102 → 38,755 (−8,347) | 52.6 → 11.3 s (×4.6) |"]
    assert md_header(te.render_reset({te.RESET: data}))[2] == "batched reset (256) ops"
    assert cite == "Generated from [reset_cpu.json](results/fetch/reset_cpu.json)."


def md_header(markdown):
    return [c.strip() for c in markdown.splitlines()[0].strip("|").split("|")]


def test_substep_cost_by_hand():
    def r(ops, ops_ratio, time_ratio, per_s=0.0):
        return {"substep_ops": ops, "ops_ratio_to_Push": ops_ratio, "time_ratio_to_Push": time_ratio,
                "ncon": 48, "nefc": 255, "substeps_per_s": per_s}
    results = {"Reach": r(23335, 0.9673, 0.4978), "Push": r(24125, 1.0, 1.0, 1102.88), "PickAndPlace": r(1, 1.008, 1.244),
               "Slide": r(26120, 1.0827, 1.0100), "Slide:no_island": r(2, 1.0689, 1.2052),
               "Slide:no_gate": r(3, 1.081, 1.059), "Slide:no_E4": r(4, 1.172, 2.174)}
    rows, _ = body(te.render_substep_cost({te.SUBSTEP_COST: {"results": results}}))
    assert rows[:2] == ["| Reach | 23,335 | 0.97 | 0.50 | 48 / 255 |", "| Push | 24,125 | 1 | 1 (1,103 substeps/s) | 48 / 255 |"]
    assert rows[3] == "| **Slide** (E4 geometry, `FootprintGate`, `ObjectIsland`) | 26,120 | 1.08 | **1.01** | 48 / 255 |"
    assert rows[4] == "| Slide without `ObjectIsland` | 2 | 1.07 | 1.21 | 48 / 255 |" and len(rows) == 7


def test_hand_shape_by_hand():
    def r(d_med, d_p90, ratio, p10, p90, err, success):
        return {"direction_diff_deg_median": d_med, "direction_diff_deg_p90": d_p90, "displacement_ratio_median": ratio,
                "displacement_ratio_p10": p10, "displacement_ratio_p90": p90, "final_puck_err_median_m": err,
                "success_with_these_actions": success}
    rows = {"original": r(0, 0, 1, 1, 1, 0, 0.48667), "original+1mm": r(0.6625, 4.354, 0.99209, 0.94036, 1.03381, 0.025470, 0.51333),
            "edited, hand meets a sphere": r(1.417, 6.005, 0.97646, 0.89672, 1.05276, 0.04481, 0.61333),
            "edited, hand meets a capsule": r(0.943, 134.84, 1.00604, 0.91848, 1.97396, 0.03512, 0.38667),
            "edited, hand meets a cylinder": r(0.4046, 2.4018, 1.00134, 0.96857, 1.03585, 0.01439, 0.46667)}
    md = te.render_hand_shape({te.HAND_SHAPE: {"rows": rows}})
    assert all(line.startswith("   ") for line in md.splitlines() if line)  # it sits in a list item
    got, cite = body(md)
    # the reference row is exact; p90 one decimal below 100 deg, none from there; ratios three significant digits;
    # 0.025470 m = 2.547 cm -> 2.5 cm
    assert [g.strip() for g in got] == [
        "| the original (reference) | 0 | 1 | 0 | 0.487 |",
        "| the original, puck moved 1 mm (C's own sensitivity) | 0.66 / 4.4 deg | 0.992 (0.940-1.03) | 2.5 cm | 0.513 |",
        "| sphere (our default) | 1.42 / 6.0 deg | 0.976 (0.897-1.05) | 4.5 cm | 0.613 |",
        "| plain capsule (caps 2.5 cm above the top) | 0.94 / 135 deg | 1.01 (0.918-1.97) | 3.5 cm | 0.387 |",
        "| the cylinder itself | 0.40 / 2.4 deg | 1.00 (0.969-1.04) | 1.4 cm | 0.467 |"]
    assert cite == "   Generated from [hand_shape_c.json](results/fetch/slide_transfer/hand_shape_c.json)."


def test_slide_failures_by_hand():
    data = {"episodes": 5, "seed": 0, "original_success": 0.4, "mjx_success": 0.8,
            "failed_in_original": [0, 1, 3], "failed_in_mjx": [3]}
    md = te.render_slide_failures({te.SLIDE_FAILURES: data})
    rows, _ = body(md)
    # 0.4 / 0.8 = 0.5; failed in the original only: {0, 1}; in MJX only: none
    assert md_header(md) == ["5 start states (seed 0)", "original", "MJX"]
    assert rows == ["| success | 0.400 | 0.800 (original / MJX 0.500) |", "| failed | 3 | 1 |",
                    "| failed in this env only | 2 | 0 |"]


# ------------------------------------------------------------------------------------ ENV_POINTMAZE.md
def test_maze_horizon_tables_by_hand():
    data = {"by_path_length": [{"path_cells": 1, "episodes": 33, "success": 1.0, "median_first_success_step": 23.0},
                               {"path_cells": 9, "episodes": 17, "success": 0.41176, "median_first_success_step": 192.5}],
            "horizon": [{"maze": "Large", "episode_length": 800, "median_path_cells": 8.0, "p90_path_cells": 13.0,
                         "max_path_cells": 19, "median_steps": 142.4, "p90_steps": 231.4, "gamma_0.95_p90": 6.99e-6,
                         "gamma_0.98_p90": 0.0093298, "gamma_0.99_p90": 0.09766, "gamma_0.995_p90": 0.7}]}
    md = te.render_maze_path_length({te.MAZE_HORIZON: data})
    assert md.splitlines()[0] == "| path (cells) | 1 | 9 |"
    # 192.5 rounds to even: 192
    assert body(md)[0] == ["| episodes | 33 | 17 |", "| success | 1.00 | 0.41 |", "| median first-success step | 23 | 192 |"]
    rows, cite = body(te.render_maze_horizon({te.MAZE_HORIZON: data}))
    assert rows == ["| Large | 800 | 8 / 13 / 19 | 142 / 231 | 7.0e-6 | **0.00933** | 0.0977 | 0.700 |"]
    assert cite == "Generated from [point_maze_horizon_medium.json](results/point_maze_horizon_medium.json) (`horizon`)."


# ------------------------------------------------------------------------------------ the specs
@pytest.mark.parametrize("spec", te.TABLES, ids=[s["name"] for s in te.TABLES])
def test_every_spec_builds_from_the_committed_files(spec):
    table = tables.Table(**spec)
    markdown = tables.build(ROOT, table)
    assert tables.cited_paths(markdown)
    assert tables.block((ROOT / table.target).read_text(encoding="utf-8"), table.name, table.target) == markdown


def test_every_descriptive_entry_names_a_table_that_is_there():
    for (target, header), reason in te.DESCRIPTIVE.items():
        heads = [h for _, h in tables.tables_outside_blocks((ROOT / target).read_text(encoding="utf-8"))]
        assert header in heads, f"{target}: no table {header!r} (a stale entry)"
        assert reason.strip()
