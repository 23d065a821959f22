"""`scripts/evaluate.py --failures DIR` (tqc_jax/analysis/failures.py): failed original-env episodes drawn beside
the MJX episode from the same start state."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tqc_jax.analysis import failures as fl
from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main

POLICIES = Path(__file__).resolve().parents[1] / "policies"


def test_bad_failures_input_is_one_line(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    reach = str(POLICIES / "FetchReach")
    cases = [
        (["--policy", str(POLICIES / "PointMaze_UMaze"), "--env", "inverted_pendulum",
          "--failures", str(tmp_path / "f")],
         "--failures: pictures of failed episodes are drawn for the Fetch envs (FetchReach, FetchPush, FetchSlide, "
         "FetchPickAndPlace) and the PointMaze envs (PointMaze_UMaze, _Open, _Medium, _Large), sparse or Dense, got "
         "'inverted_pendulum'"),
        (["--policy", reach, "--failures", str(a_file)], f"--failures {a_file}: exists and is not a folder"),
        (["--policy", reach, "--failures", str(tmp_path / "f"), "--failure-count", "0"],
         "--failure-count must be positive, got 0"),
        (["--policy", reach, "--failures", str(tmp_path / "f"), "--failure-frames", "-1"],
         "--failure-frames must be positive, got -1"),
        (["--run", str(tmp_path), "--failures", str(tmp_path / "f"), "--plot-distribution", str(tmp_path / "d.png")],
         "give --failures DIR or --plot-distribution PATH, not both"),
    ]
    for args, message in cases:
        assert evaluate_main(args) == EXIT_BAD_INPUT, args
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and "\n" not in err, err
    assert not (tmp_path / "f").exists()


def test_fetch_task_names_and_frame_steps():
    names = ("FetchSlide", "FetchReachDense", "PointMaze_Medium", "PointMaze_UMazeDense")
    assert [fl.failure_family(n) for n in names] == ["fetch", "fetch", "point_maze", "point_maze"]
    for bad in ("FetchPushy", "PointMaze_Huge", "ant", "", None):
        with pytest.raises(fl.FailuresError):
            fl.failure_family(bad)
    assert fl.fetch_task("FetchPush") == ("Push", False)
    assert fl.fetch_task("FetchPickAndPlaceDense") == ("PickAndPlace", True)
    for bad in ("FetchPushy", "PointMaze_UMaze", "", None):
        with pytest.raises(fl.FailuresError):
            fl.fetch_task(bad)
    assert fl.frame_steps(50, 8) == [0, 7, 14, 21, 29, 36, 43, 50]  # round(50 k / 7)
    assert fl.frame_steps(3, 8) == [0, 1, 2, 3]  # never more frames than steps + 1
    assert fl.frame_steps(50, 1) == [0]


SCRIPT = Path(__file__).resolve().parent / "scripts" / "still_policy_failures.py"


@pytest.mark.slow  # builds and compiles MJX FetchReach, renders 2 x 51 frames per drawn episode
def test_still_policy_fails_alike_in_both_envs_and_is_drawn(tmp_path):
    """A policy that never moves (tests/scripts/still_policy_failures.py, in its own process: MUJOCO_GL is read
    when MuJoCo is first imported, egl unless set)."""
    proc = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path)], capture_output=True, text=True,
                          timeout=1200)  # timeout: only a guard against a hung process
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    if "no_gl" in s:
        pytest.skip(f"no OpenGL context here: {s['no_gl']}")
    rows = s["per_episode"]
    # the hand holds still: the final goal distance is the start's in both envs to a few millimetres (the mocap
    # weld is soft, so the hand sags by about a millimetre over 50 steps, a little differently in float32 MJX and
    # float64 C MuJoCo: 1.2 mm at most in this draw), and each env's success is its distance < 5 cm
    for r in rows:
        assert abs(r["original"]["distance"] - r["mjx"]["distance"]) < 5e-3, r
        for e in ("original", "mjx"):
            assert r[e]["success"] == float(r[e]["distance"] < 0.05), r
    failed = [i for i, r in enumerate(rows) if r["original"]["success"] == 0.0]
    assert s["failed_in_original"] == failed and len(failed) >= 2  # the goal range is 15 cm: most fail
    assert [d["episode"] for d in s["drawn"]] == failed[:2]
    assert json.loads((tmp_path / "failures.json").read_text())["failed_in_original"] == failed

    from PIL import Image

    for d in s["drawn"]:
        gif = Image.open(d["gif"])
        assert gif.n_frames == 51 and gif.size == (2 * 64, 48)  # steps 0..50, original | MJX
        frame = np.asarray(gif.convert("RGB"))
        left, right = frame[:, :64].astype(float), frame[:, 64:].astype(float)
        assert left.std() > 5 and right.std() > 5  # a scene, not a blank
        assert np.abs(left - right).mean() < 40  # the same start state from the same camera
        assert Image.open(d["png"]).size[0] > Image.open(d["png"]).size[1]  # a strip: 4 frames wide, 2 high
