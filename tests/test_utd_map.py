"""benchmarks/utd_map.py: the TQC/SAC map's numbers, worked out by hand from a tiny log and run dir."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import utd_map  # noqa: E402


def write_run_dir(d: Path, seeds):
    """seeds: one list of (step, run_time, eval_return) per seed."""
    for i, rows in enumerate(seeds):
        s = d / f"seed_{i}"
        s.mkdir(parents=True)
        s.joinpath("metrics.jsonl").write_text(
            "\n".join(json.dumps({"step": a, "wall_time": t, "run_time": t - 5.0, "eval_return": r}) for a, t, r in rows)
            + "\n" + json.dumps({"step": 50, "run_time": 1.0, "train_return": 3.0}) + "\n")
    d.joinpath("summary.json").write_text(json.dumps({"compile_s": {"chunk": 12.5}, "device": "gpu x1 (NVIDIA H200)"}))


def test_the_map_from_a_log_and_a_run_dir(tmp_path):
    # SAC from its log: the console's steps/s is env steps per seed over the run's time, so t = step / rate:
    # 100 / 10 = 10 s, 200 / 10 = 20 s, 204 / 6.8 = 30 s.
    tmp_path.joinpath("toy_utd0.5_sac.log").write_text(
        "compiled the training chunk (its evaluation inside) in 7.0 s\n"
        "step 100  10 steps/s  eval return 10.0\nstep 150  11 steps/s  \n"
        "step 200  10 steps/s  eval return 20.0\nstep 204  6.8 steps/s  eval return 40.0\n")
    # TQC from its run dir, 2 seeds: means 20 (t 15 s), 30 (t 25 s), 60 (t 40 s); at 204 the seeds are 50 and 70.
    write_run_dir(tmp_path / "toy_utd0.5_tqc", [[(100, 14.0, 10.0), (200, 25.0, 20.0), (204, 40.0, 50.0)],
                                                [(100, 15.0, 30.0), (200, 24.0, 40.0), (204, 39.0, 70.0)]])
    cells = utd_map.find_cells([tmp_path])
    assert sorted(cells) == [("toy", "0.5", "sac"), ("toy", "0.5", "tqc")]
    assert cells[("toy", "0.5", "sac")]["compile_s"] == 7.0 and cells[("toy", "0.5", "tqc")]["compile_s"] == 12.5
    (row,) = utd_map.rows_of(cells, steps=200)
    # equal env steps: 200 (+2 %: 204 is inside): TQC 60 +- 10 (seeds 50, 70), SAC 40 -> 1.5
    assert row["tqc"]["at_steps"]["mean"] == 60.0 and row["tqc"]["at_steps"]["std"] == 10.0
    assert row["sac"]["at_steps"]["mean"] == 40.0 and row["ratio_at_steps"] == 1.5
    # the row's clock is the shorter of its two cells: SAC's 30 s; TQC's last evaluation by then is at 200 (t 25 s): 30
    assert abs(row["clock_s"] - 30.0) < 1e-6
    assert row["tqc"]["at_clock"]["mean"] == 30.0 and abs(row["ratio_at_clock"] - 30.0 / 40.0) < 1e-12
    # AUC over env steps 100..204, trapezoids / span: TQC (100*25 + 4*45) / 104, SAC (100*15 + 4*30) / 104
    assert abs(row["tqc"]["auc"] - (2500 + 180) / 104) < 1e-9 and abs(row["sac"]["auc"] - (1500 + 120) / 104) < 1e-9
    md = utd_map.table([row], 200)
    assert "| toy | 0.5 | 60 ± 10 @0.00M | 40 @0.00M | 1.50 |" in md and md.rstrip().endswith("| ? / H200 |")


def test_bad_input_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks/utd_map.py"), "--runs", str(tmp_path / "nope"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "nope" in r.stderr
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks/utd_map.py"), "--runs", str(tmp_path),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "no cell named" in r.stderr
