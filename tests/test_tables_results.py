"""The tables of README.md, docs/RESULTS.md and docs/EXPERIMENTS.md (`tqc_jax.analysis.tables_results`): each
renderer on a tiny hand-made input, its cells worked out by hand; and no table of those files is typed by hand.
Plain JSON and text: no JAX."""

import json
from pathlib import Path

from tqc_jax.analysis import tables
from tqc_jax.analysis import tables_results as tr
from tqc_jax.analysis import tables_summary as ts

ROOT = Path(__file__).resolve().parent.parent


def test_no_table_of_readme_results_or_experiments_is_typed_by_hand():
    mine = ("README.md", "docs/RESULTS.md", "docs/EXPERIMENTS.md")
    assert [h for h in tables.hand_typed(ROOT) if h.startswith(mine)] == []


def test_numbers_round_halves_up_with_or_without_thousands():
    assert tr.fixed(558.5, 0) == "559" and tr.fixed(1038.38, 0) == "1,038" and tr.fixed(1000.0, 1, "") == "1000.0"
    assert tr.pm(-3.94, 8.81) == "-3.9 ± 8.8" and tr.pm(-112.9, 13.4, minus="\u2212") == "\u2212112.9 ± 13.4"
    assert tr.pm(11.79, 17.89, plus="+") == "+11.8 ± 17.9" and tr.pm(-0.04, 1.0) == "0.0 ± 1.0"
    assert tr.mean_std([1.0, 3.0]) == (2.0, 1.0)  # population std: sqrt(((1-2)^2 + (3-2)^2) / 2) = 1


def grid_cell(label, algo, curves, bias, auc=(500.0, 10.0), final=(1000.0, 0.0, [1000.0, 1000.0]), n=25, nc=3, d=2,
              final_bias=(-20.0, 2.0), wall=100.4):
    return {"label": label, "algo": algo, "agent": {"n_quantiles": n, "n_critics": nc, "drop_per_critic": d},
            "curve": {"steps": [2000, 4000, 6000], "values": curves},
            "final": {"mean": final[0], "std": final[1], "per_seed": final[2]},
            "auc": {"mean": auc[0], "std": auc[1]},
            "bias": {"steps": [2000, 4000, 6000], "bias_mean": bias},
            "final_bias": {"mean": {"mean": final_bias[0], "std": final_bias[1]}}, "wall_time_s": wall}


def test_ip_returns_first_evaluation_at_1000_per_seed_with_a_near_miss():
    # Seed 0 reaches 1000 at 4k; seed 1 at 6k with 950 (>= 900) at 4k before it; seed 2 never.
    cell = grid_cell("sac", "sac", [[10.0, 1000.0, 1000.0], [20.0, 950.0, 1000.0], [5.0, 6.0, 7.0]], [[0.0] * 3] * 3,
                     auc=(517.06, 48.66), final=(669.0, 468.0, [1000.0, 1000.0, 7.0]))
    md = tr.render_ip_returns({tr.IP: {"cells": [cell]}})
    assert md.splitlines()[2] == "| sac | 669.0 ± 468.0 | 517.1 ± 48.7 | 4k, 6k (950 at 4k), not reached |"


def test_ip_bias_is_the_mean_and_std_over_seeds_at_each_evaluation():
    # tqc d=5 seeds' bias at 2k: -10, -14 -> -12.0 ± 2.0; sac at 6k: 3, 5 -> 4.0 ± 1.0.
    tqc = grid_cell("tqc N=25 d=5 Nc=3", "tqc", [], [[-10.0, 0.0, 1.0], [-14.0, 0.0, 1.0]], d=5)
    sac = grid_cell("sac", "sac", [], [[0.0, 2.0, 3.0], [0.0, 2.0, 5.0]])
    lines = tr.render_ip_bias({tr.IP: {"cells": [tqc, sac]}}).splitlines()
    assert lines[0] == "| env steps | tqc d=5 | sac (mean of 2) |"
    assert lines[2] == "| 2,000 | -12.0 ± 2.0 | 0.0 ± 0.0 |" and lines[4] == "| 6,000 | 1.0 ± 0.0 | 4.0 ± 1.0 |"


def test_ip_atoms_names_the_varied_factor_bolds_the_best_auc_and_an_overestimation():
    n5 = grid_cell("tqc N=5 d=2 Nc=3", "tqc", [], [], n=5, auc=(766.2, 16.0), final_bias=(-24.8, 1.9), wall=171.4)
    nc2 = grid_cell("tqc N=25 d=2 Nc=2", "tqc", [], [], nc=2, auc=(679.6, 45.4))
    ddpg = grid_cell("ddpg", "ddpg", [], [], auc=(263.5, 133.0), final=(558.5, 337.4, [1000.0, 494.625, 180.875]),
                     final_bias=(11.79, 17.89), wall=55.6)
    lines = tr.render_ip_atoms({tr.IP_ATOMS: {"cells": [n5, nc2, ddpg]}}).splitlines()
    assert lines[2] == "| tqc N=5 | 1000 ± 0 | **766.2 ± 16.0** | -24.8 ± 1.9 | 171 s |"
    assert lines[3].startswith("| tqc N_c=2 | 1000 ± 0 | 679.6 ± 45.4 |")
    # 558.5 -> 559, 494.625 -> 495, 180.875 -> 181 (halves up); +11.8 in bold: the mean estimate above the MC return.
    assert lines[4] == "| ddpg | 559 ± 337 (1000, 495, 181) | 263.5 ± 133.0 | **+11.8 ± 17.9** | 56 s |"


def ms(mean, std, n=5):
    return {"mean": mean, "std": std, "n": n}


def test_paper_table_rows_ratios_and_the_papers_row():
    ant = {"task": "ant", "common_env_steps": 5017600,
           "tqc_at_steps": {"return": ms(1038.4, 203.8), "auc": ms(802.4, 98.1)},
           "sac_at_steps": {"return": ms(1721.5, 178.9), "auc": ms(1253.7, 99.7)},
           "ratio_final": 0.6032, "ratio_auc": 0.64, "wall_clock_s": 126.24, "ratio_wall_clock": 0.2628,
           "tqc_at_clock": {"return": ms(452.4, 77.9)}, "sac_at_clock": {"return": ms(1721.5, 178.9)},
           "paper": {"tqc": 6431, "sac": 5876}}
    walker = {"task": "walker2d", "common_env_steps": 1024000,  # one evaluation: AUC = the return
              "tqc_at_steps": {"return": ms(247.7, 22.6), "auc": ms(247.7, 22.6)},
              "sac_at_steps": {"return": ms(272.7, 47.0), "auc": ms(272.7, 47.0)},
              "ratio_final": 0.9086, "ratio_auc": 0.9086, "wall_clock_s": 151.95, "ratio_wall_clock": float("nan"),
              "tqc_at_clock": {"return": ms(float("nan"), float("nan"), 0)},
              "sac_at_clock": {"return": ms(272.7, 47.0)},
              "paper": {"tqc": 5134, "sac": 4682}}
    lines = tr.render_paper_table({tr.PAPER_TABLE: [ant, walker]}).splitlines()
    assert lines[2] == ("| ant | 5,017,600 | 1,038 ± 204 | 1,722 ± 179 | **0.60** | 802 ± 98 | 1,254 ± 100 | **0.64** "
                        "| 126 | 452 ± 78 | 1,722 ± 179 | **0.26** |")
    # 6431 / 5876 = 1.0945 -> 1.09; the regime is named on the first paper row only
    assert lines[3] == ("| ant, **the paper's** (1 env, 1 update per env step, Gym v3, ~1-3M steps) |  | 6,431 | 5,876 "
                        "| 1.09 |  |  |  |  |  |  |  |")
    assert lines[4] == ("| walker2d | 1,024,000 | 248 ± 23 | 273 ± 47 | **0.91** | = final (one evaluation) |  |  "
                        "| 152 | no evaluation yet | 273 ± 47 | n/a |")
    assert lines[5].startswith("| walker2d, **the paper's** |  | 5,134 | 4,682 | 1.10 |")  # 5134 / 4682 = 1.0965


def test_ant_bias_rows_where_every_cell_evaluated_then_the_last_common_step():
    def seed(ret, bias):  # one d = 0 seed's metrics.jsonl: a training line, then one evaluation at 1M
        return ('{"step": 10, "actor_loss": 1.0}\n'
                f'{{"env_steps": 1000000, "eval_return": {ret}, "probe_bias_mean": {bias}}}\n')

    def cell(algo, d, values, bias):  # a grid cell evaluated at 1M and 2M, 2 seeds
        steps = [1000000, 2000000]
        return {"algo": algo, "agent": {"drop_per_critic": d} if algo == "tqc" else {},
                "curve": {"steps": steps, "values": values}, "bias": {"steps": steps, "bias_mean": bias}}

    d2 = cell("tqc", 2, [[600.0, 900.0], [800.0, 1100.0]], [[-40.0, -100.0], [-38.0, -106.0]])
    sac = cell("sac", None, [[700.0, 1700.0], [700.0, 1700.0]], [[-30.0, -90.0], [-31.0, -96.0]])
    files = {tr.ANT: {"cells": [d2, sac]}, f"{tr.ANT_D0}/seed_0/metrics.jsonl": seed(400.0, 5.0),
             f"{tr.ANT_D0}/seed_1/metrics.jsonl": seed(500.0, -13.0)}
    lines = tr.render_ant_bias(files).splitlines()
    # d=0 at 1M: returns 400, 500 -> 450 ± 50; bias 5, -13 -> -4.0 ± 9.0 (the minus sign U+2212)
    assert lines[2] == ("| 1,000,000 | 450 ± 50 | −4.0 ± 9.0 | 700 ± 100 | −39.0 ± 1.0 | 700 ± 0 "
                        "| −30.5 ± 0.5 |")
    assert lines[3] == "| 2,000,000 | (not reached) |  | 1,000 ± 100 | −103.0 ± 3.0 | 1,700 ± 0 | −93.0 ± 3.0 |"


def test_markdown_table_is_the_scripts_first_table_as_it_is():
    sources, render = tr.markdown_table("docs/results/x/results.md", "docs", "`x.py`")
    text = "3 seeds per cell.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n## more\n\n| c |\n|---|\n"
    assert sources(ROOT) == ["docs/results/x/results.md"]
    assert render({"docs/results/x/results.md": text}) == (
        "| a | b |\n|---|---|\n| 1 | 2 |\n\nGenerated by `x.py` in [results.md](results/x/results.md).")


def test_fetch_h200_bolds_the_first_evaluation_at_the_threshold_and_joins_the_original_env_record():
    push = {"name": "FetchPush", "threshold": 0.95, "seeds": [{"reached": True, "curve": {
        "steps": [512000, 1024000, 1536000], "values": [0.5, 0.967, 0.99], "clock": [170.2, 197.5, 225.5]}}]}
    slide = {"name": "FetchSlide (sharing the card)", "threshold": 0.8, "seeds": [{"reached": False, "curve": {
        "steps": [512000], "values": [0.0064], "clock": [219.6]}}]}
    original = {"columns": ["run", "original env (200 episodes)"], "rows": [["FetchPush", "**0.99**"]]}
    md = tr.render_fetch_h200({tr.FETCH_H200: {"results": [push, slide]}, tr.FETCH_H200_ORIGINAL: original},
                              evaluations=2)
    lines = md.splitlines()
    assert lines[0] == "| run | 0.5M | 1.0M | at the end | original env (200 episodes) |"
    # the clock 225.5 rounds up to 226; the end is the last evaluation, at 1.54M
    assert lines[2] == ("| FetchPush, card to itself | 0.500 (170 s) | **0.967** (198 s) | 0.990 at 1.54M (226 s) "
                        "| **0.99** |")
    assert lines[3] == ("| FetchSlide, sharing the card | 0.006 (220 s) |  | 0.006 at 0.51M (220 s): 0.8 not reached "
                        "|  |")


def test_summary_rows_are_built_from_a_run_folder_and_the_record_fills_its_places(tmp_path):
    # A run evaluated at 20 and 40 env steps. Its clock: 10 s (the first chunk), 11 (a 1 s chunk), 23 (the first
    # evaluating chunk: 12 s), 24 (1 s), 27 (a 3 s evaluating chunk). Compilation: (10 - 1) + (12 - 3) = 18 -> ~20 s.
    f = "docs/results/T_cpu"
    csv = "env_steps,wall_time,eval_success\n10,10.0,\n15,11.0,\n20,23.0,0.5\n30,24.0,\n40,27.0,0.96\n"
    record = {"columns": ["task", "a", "b"], "rows": [["*heading*", "", ""]],
              "provenance": {"machine": "M", "date": "D"}, "source": "typed."}
    files = {f"{f}/summary.json": {"summary": {"env": "T", "wall_time_s": 27.4, "device": "gpu x1 (NVIDIA H100 80GB)"}},
             f"{f}/metrics.csv": csv,
             f"{f}/eval_mjx_1000.json": {"success_rate": 0.8, "success_stderr": 0.0124, "episodes": 1000},
             f"{f}/eval_gym_300.json": {"success_rate": 0.9, "success_stderr": 0.0, "episodes": 300}, ts.RECORD: record}
    rows = (ts.RECORDED, ts.row(ts.run_folder(f, "eval_gym_300.json", 0.9, 0.95), "{task} on {card}, >= {thr}",
                                "{mjx:.3f} ± {mjx_se:.3f} ({mjx_n}), original {gym:.2f} ({gym_n}), x{ratio:.3f}",
                                "{first_k:.2f}k of {total_k:.2f}k at {to_s:.0f} s (~{compile:.0f} s), {end_s:.0f} s; "
                                "peak {peak} at {peak_m:.5f}M"))
    assert ts.sources(tmp_path, rows) == [ts.RECORD] + [p for p in files if p != ts.RECORD]
    lines = ts.render(files, rows).splitlines()
    assert lines[:3] == ["| task | a | b |", "|---|---|---|", "| *heading* |  |  |"]
    # 0.9 / 0.8 = 1.125; the first evaluation >= 0.95 is the last (40 steps = 0.04k, at 27.0 s), also the peak.
    assert lines[3] == ("| T on H100, >= 0.9 | 0.800 ± 0.012 (1000), original 0.90 (300), x1.125 | "
                        "0.04k of 0.04k at 27 s (~20 s), 27 s; peak 0.96 at 0.00004M |")
    assert "[T_cpu](results/T_cpu). The other rows from the record [results_summary.json]" in lines[5]
    assert lines[5].endswith("(M, D): typed.")
    (tmp_path / ts.RECORD).parent.mkdir(parents=True)
    (tmp_path / ts.RECORD).write_text(json.dumps(record))
    assert ts.validate(tmp_path, rows) == []
    assert ts.validate(tmp_path, rows + (ts.RECORDED,)) == [
        f"{ts.RECORD} holds 1 rows, the table has 2 places for recorded rows"]
