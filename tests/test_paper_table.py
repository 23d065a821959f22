"""benchmarks/paper_table.py: TQC against SAC at equal env steps and at equal wall-clock, on hand-made metrics."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import paper_table  # noqa: E402

# Two seeds per cell; (env_steps, wall_time, eval_return) of each evaluation.
TQC = [[(100, 10, 10), (200, 20, 30)], [(100, 12, 20), (200, 22, 50)]]
SAC = [[(100, 15, 40), (200, 30, 60)], [(100, 16, 20), (200, 32, 80)]]


def write_cell(root: Path, label: str, seeds) -> None:
    for k, evals in enumerate(seeds):
        d = root / "cells" / label / f"seed_{k}"
        d.mkdir(parents=True)
        lines = [{"env_steps": 50, "wall_time": 1.0, "critic_loss": 1.0}]  # a chunk without an evaluation
        lines += [{"env_steps": s, "wall_time": w, "eval_return": r} for s, w, r in evals]
        (d / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in lines))


def test_equal_env_steps_and_equal_wall_clock(tmp_path):
    task = tmp_path / "ant"
    write_cell(task, "tqc_N=25_d=2_Nc=3", TQC)
    write_cell(task, "sac", SAC)
    row = paper_table.task_row(task)
    assert row["common_env_steps"] == 200 and row["seeds"] == 2
    # At 200 env steps: TQC 30, 50 -> 40 +- 10; SAC 60, 80 -> 70 +- 10.
    assert row["tqc_at_steps"]["return"] == {"mean": 40.0, "std": 10.0, "n": 2}
    assert row["sac_at_steps"]["return"]["mean"] == 70.0
    assert row["ratio_final"] == pytest.approx(40 / 70)
    # AUC (trapezoid over 100..200, divided by the span): TQC (10+30)/2 = 20 and (20+50)/2 = 35; SAC 50 and 50.
    assert row["tqc_at_steps"]["auc"]["mean"] == 27.5 and row["sac_at_steps"]["auc"]["mean"] == 50.0
    # TQC reached 200 steps at 21 s on average, SAC at 31 s: at 21 s SAC's latest evaluations are those at
    # 100 steps (15 s and 16 s): 40 and 20 -> 30. TQC / SAC = 40 / 30.
    assert row["wall_clock_s"] == 21.0
    assert row["sac_at_clock"]["return"]["mean"] == 30.0 and row["sac_at_clock"]["env_steps"] == [100, 100]
    assert row["ratio_wall_clock"] == pytest.approx(40 / 30)
    assert row["paper"] == {"sac": 5876, "tqc": 6431}


def test_cli_writes_the_table_and_refuses_a_non_grid_dir(tmp_path, capsys):
    task = tmp_path / "hopper"
    write_cell(task, "tqc_N=25_d=5_Nc=3", TQC)
    write_cell(task, "sac", SAC)
    assert paper_table.main([str(task), "--out", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "paper_table.md").read_text()
    assert "| hopper | tqc_N=25_d=5_Nc=3 vs sac | 2 | 200 |" in md and "the paper's" in md
    assert (tmp_path / "out" / "paper_table.png").stat().st_size > 0
    assert paper_table.main([str(tmp_path / "out"), "--out", str(tmp_path / "o2")]) == 2
    assert "not a grid task directory" in capsys.readouterr().err
