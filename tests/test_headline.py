"""The README's headline tables (`tqc_jax.analysis.headline`): each kind of results file read by hand-made
examples, and the rendered rows against rows written out by hand. Plain JSON and text: no JAX."""

import json
from pathlib import Path

from tqc_jax.analysis import headline
from tqc_jax.analysis.tables import Table, build


def put(root: Path, rel: str, value) -> str:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(value if isinstance(value, str) else json.dumps(value))
    return rel


def example(root: Path) -> None:
    tts = put(root, "r/tts.json", [
        {"env": "Push", "git_rev": "old", "reached": True, "seconds_to_threshold": 1.0, "env_steps_to_threshold": 1,
         "final_value": 1.0, "card": "NVIDIA X", "date": "2026-01-01T00:00:00"},
        {"env": "Push", "git_rev": "abc", "reached": True, "seconds_to_threshold": 90.4, "env_steps_to_threshold": 1_500_000,
         "final_value": 0.97, "card": "NVIDIA H200", "date": "2026-12-25T10:00:00"}])
    camp = put(root, "r/campaign.json", {"started_at": 0.0, "results": [
        {"name": "Pick", "device": "gpu x1 (NVIDIA H100 80GB HBM3)", "best": {"mean": 0.95}, "env_steps": {"mean": 3e6},
         "seeds": [{"reached": True, "since_launch_to_threshold_s": 200.0, "steps_to_threshold": 2_000_000},
                   {"reached": True, "since_launch_to_threshold_s": 250.0, "steps_to_threshold": 2_500_000},
                   {"reached": False}]},
        {"name": "Slide", "device": "gpu x1 (NVIDIA H200)", "best": {"mean": 0.7614}, "env_steps": {"mean": 4.81e6},
         "seeds": [{"reached": False}]}]})
    csv = put(root, "r/metrics.csv", "step,run_time,eval_success\n100,1.0,\n200,2.0,0.5\n300,3.5,0.96\n400,4.0,1.0\n")
    put(root, "policies/Push/provenance.json", {"original_env": {"success": 0.9861, "episodes": 1000}})
    put(root, headline.SPEC, {"goal": [
        {"task": "Push", "threshold": 0.95, "from": {"file": tts, "kind": "time_to_solve", "git_rev": "abc"}, "reference": "ref A"},
        {"task": "Pick", "threshold": 0.9, "from": {"file": camp, "kind": "campaign", "commit": "c1"}, "reference": "-"},
        {"task": "Slide", "threshold": 0.8, "from": {"file": camp, "kind": "campaign", "commit": "c2"}, "reference": "-"},
        {"task": "Maze", "threshold": 0.95, "from": {"file": csv, "kind": "metrics_csv", "card": "H100", "date": "d"},
         "reference": "-"}], "tqc_sac": []})


def test_goal_rows_by_hand(tmp_path):
    example(tmp_path)
    assert headline.problems(tmp_path) == []
    table = Table("g", "README.md", headline.goal_sources, headline.render_goal, headline.problems)
    rows = build(tmp_path, table).splitlines()
    assert rows[2] == ("| Push | 0.95 | **90 s** (from process start) | 1.50M | 1/1 | H200, 2026-12-25, abc "
                       "([tts.json](r/tts.json)) | 0.986 (1000 ep.) | ref A |")
    # the slowest reaching seed's time (250 s), 2 of 3 seeds
    assert rows[3] == ("| Pick | 0.9 | **250 s** (since launch) | 2.50M | 2/3 | H100, 1970-01-01, c1 "
                       "([campaign.json](r/campaign.json)) | no policy yet | - |")
    assert rows[4].startswith("| Slide | 0.8 | not reached: best 0.761 | 4.8M | 0/1 | H200, 1970-01-01, c2 ")
    # the first evaluation at or above 0.95: step 300 at 3.5 s on the loop's clock
    assert rows[5].startswith("| Maze | 0.95 | **4 s** (the loop's clock) | 0.00M | 1/1 | H100, d, ? ")


def test_tqc_sac_row_by_hand(tmp_path):
    def summary(mean, std, wall):
        return {"env": "ant", "env_steps": 1_011_200, "device": "gpu x1 (NVIDIA H200)",
                "final_mean_std": {"eval_return": {"mean": mean, "std": std}},
                "per_seed": [{"wall_time_s": wall - 1}, {"wall_time_s": wall}]}
    t = put(tmp_path, "r/t.json", summary(1500.0, 100.0, 200.0))
    s = put(tmp_path, "r/s.json", summary(1200.0, 300.0, 140.0))
    put(tmp_path, headline.SPEC, {"goal": [], "tqc_sac": [{"label": "L", "from": {"tqc": t, "sac": s}}]})
    table = Table("t", "README.md", headline.tqc_sac_sources, headline.render_tqc_sac, headline.problems)
    assert build(tmp_path, table).splitlines()[2] == (
        "| ant | L | 1.01M | 1,500 ± 100 | 1,200 ± 300 | **1.25** | 200 s / 140 s | H200 | [t.json](r/t.json), [s.json](r/s.json) |")


def test_a_missing_file_or_kind_is_named(tmp_path):
    example(tmp_path)
    spec = json.loads((tmp_path / headline.SPEC).read_text())
    spec["goal"][0]["from"]["kind"] = "guess"
    spec["goal"][1]["from"]["file"] = "r/nope.json"
    (tmp_path / headline.SPEC).write_text(json.dumps(spec))
    got = headline.problems(tmp_path)
    assert any("'guess'" in p for p in got) and any("r/nope.json" in p for p in got)


def test_the_pictures_data_by_hand(tmp_path):
    example(tmp_path)
    put(tmp_path, headline.UTD_MAP, {"steps": 1000, "rows": [
        {"env": "ant", "utd": 0.03, "ratio_at_steps": 0.5, "steps": 1020, "card": "H100"},
        {"env": "hopper", "utd": 0.125, "ratio_at_steps": 1.3, "steps": 410, "card": "H200"},  # stopped early: left out
        {"env": "ant", "utd": 0.5, "ratio_at_steps": None, "steps": 1020}]})
    d = headline.figure_data(tmp_path)
    assert d["tqc_over_sac"] == [{"env": "ant", "utd": 0.03, "ratio": 0.5, "card": "H100"}]
    assert [(g["task"], g["seconds"]) for g in d["goal"]] == [("Push", 90.4), ("Pick", 250.0), ("Slide", None),
                                                               ("Maze", 3.5)]
    assert headline.update_figure(tmp_path, write=False) == [f"the headline picture's data in {headline.FIGURE_DATA}"]
