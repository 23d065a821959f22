"""`scripts/evaluate.py --failures DIR` with a PointMaze policy (tqc_jax/analysis/maze_failures.py): episodes in the
original env, the same start states in our analytic env, the failures drawn on the map. UMaze only (300 steps an
episode), a few episodes; no MJX."""

import json
from pathlib import Path

import numpy as np
import pytest

from tqc_jax.analysis import maze_failures as mf
from tqc_jax.analysis.evaluation import evaluate_gym, make_gym
from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main
from tqc_jax.run.policy import load_policy, write_export

POLICIES = Path(__file__).resolve().parents[1] / "policies"
UMAZE = POLICIES / "PointMaze_UMaze"
CORRIDOR = [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]  # UMaze's free cells, end to end


@pytest.fixture(autouse=True)
def default_mujoco_gl(monkeypatch):
    """`--failures` sets MUJOCO_GL=egl where none is set (the Fetch pictures render), and MuJoCo fixes its GL when it
    is first imported: "glfw", what an unset MUJOCO_GL gives, keeps this process as the other tests expect it (the
    maze pictures render nothing); the variable is restored afterwards."""
    monkeypatch.setenv("MUJOCO_GL", "glfw")


def still_export(path: Path) -> Path:
    """The UMaze export with zero weights: its action is tanh(0) = 0 in every state, so the ball (at rest after the
    reset, no force) never moves in either env. Every reset puts it in another cell than the goal's, at least
    0.5 from it per axis (noise +-0.25 about centres 1 apart), so every episode fails, at its start's distance."""
    config = json.loads((UMAZE / "config.json").read_text())
    config.pop("files", None)  # checksums, where the export has them: write_export makes the new files' own
    actor = {k: np.zeros_like(v) for k, v in np.load(UMAZE / "actor.npz").items()}
    write_export(path, {"actor.npz": actor, "normalizer.npz": dict(np.load(UMAZE / "normalizer.npz"))}, config)
    return path


def test_first_step_within_the_goal_radius():
    goal = np.array([1.0, 0.0])
    path = np.array([[1.0, 0.1], [2.0, 0.0], [1.45, 0.0], [1.0, 0.5], [1.0, 0.44]])  # t = 0 is within: not counted
    assert mf.first_within(path, goal) == 2  # |(1.45, 0) - (1, 0)| = 0.45 <= 0.45
    assert mf.first_within(path[:2], goal) is None


def test_bad_maze_failure_input_is_one_line(tmp_path, capsys):
    for flag, value in (("--failure-frames", "3"), ("--width", "100"), ("--height", "80")):
        args = ["--policy", str(UMAZE), "--failures", str(tmp_path / "f"), flag, value]
        assert evaluate_main(args) == EXIT_BAD_INPUT, args
        err = capsys.readouterr().err.strip()
        assert err == (f"error: {flag} {value}: PointMaze_UMaze's failure pictures are drawn from the map, not from "
                       f"rendered frames; {flag} applies to the Fetch envs' strips only"), err
    with pytest.raises(mf.FailuresError, match="maze pictures are drawn for the PointMaze envs only"):
        mf.maze_task("FetchPush")
    assert not (tmp_path / "f").exists()


def test_a_still_policy_fails_every_episode_at_its_start_distance(tmp_path, capsys):
    out = tmp_path / "f"
    args = ["--policy", str(still_export(tmp_path / "still")), "--failures", str(out), "--episodes", "3",
            "--seed", "5", "--failure-count", "2"]
    assert evaluate_main(args) == 0
    assert "success 0.000 in the original, 0.000 in ours; 3 failed in the original, 2 drawn" in capsys.readouterr().out
    s = json.loads((out / "failures.json").read_text())
    env = make_gym("PointMaze_UMaze")
    for i, r in enumerate(s["per_episode"]):
        obs, _ = env.reset(seed=5 + i)  # episode i is the original's reset with seed + i
        assert r["reset_seed"] == 5 + i and r["start"] == obs["achieved_goal"].tolist()
        assert r["goal"] == obs["desired_goal"].tolist()
        start_to_goal = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        # the original (float64) holds the ball exactly where it was: qvel stays 0, qpos + 0.01 * 0 = qpos
        start, goal = tuple(r["start_cell"]), tuple(r["goal_cell"])
        assert start != goal and r["path_cells"] == abs(CORRIDOR.index(start) - CORRIDOR.index(goal))
        assert r["original"] == {"success": 0.0, "distance": start_to_goal, "first_success_step": None,
                                 "end_cell": list(start), "closest_path_cells": r["path_cells"]}
        # ours: the same, from float32 positions of at most 2 m (rounding <= 1.2e-7 per coordinate)
        assert abs(r["ours"].pop("distance") - start_to_goal) < 1e-6
        assert r["ours"] == {"success": 0.0, "first_success_step": None, "end_cell": list(start),
                             "closest_path_cells": r["path_cells"]}
    env.close()
    assert s["failed_in_original"] == s["failed_in_ours"] == [0, 1, 2] and s["original_success"] == 0.0
    assert [d["episode"] for d in s["drawn"]] == [0, 1]
    assert all(t["success"] == 0.0 for t in s["by_path_length"]["original"] + s["by_path_length"]["ours"])
    assert sum(t["episodes"] for t in s["by_path_length"]["original"]) == 3
    assert sorted(p.name for p in out.iterdir()) == ["failure_0.png", "failure_1.png", "failures.json", "failures.png",
                                                     "success_by_path_length.png"]
    from PIL import Image

    for name, size in (("failures.png", (840, 420)), ("failure_0.png", (420, 420)),
                       ("success_by_path_length.png", (600, 360))):
        img = Image.open(out / name)
        assert img.size == size and np.asarray(img.convert("L")).std() > 5, name  # figsize x 100 dpi, not blank


def test_the_committed_umaze_policy_scores_as_the_gym_evaluation(tmp_path):
    policy = load_policy(UMAZE)
    s = mf.maze_failure_pictures(policy, "PointMaze_UMaze", tmp_path, episodes=3, seed=11)
    # the same resets (seed + i), the same NumPy actor and C MuJoCo: the same outcome, to the bit
    assert s["original_success"] == evaluate_gym(policy, "PointMaze_UMaze", 3, 11)["success_rate"]
    assert s["ours"] == {"env": "PointMaze_UMaze", "physics": "analytic"} and s["original_env"] == "PointMaze_UMaze-v3"
    for r in s["per_episode"]:
        for e in ("original", "ours"):
            # each env's success is its own final distance within 0.45 (ours: the env's float32 rule against our
            # float64 distance of its float32 positions; a last step within 1e-5 of 0.45 would not decide it)
            if abs(r[e]["distance"] - 0.45) > 1e-5:
                assert r[e]["success"] == float(r[e]["distance"] <= 0.45), r
            if r[e]["success"]:
                assert 1 <= r[e]["first_success_step"] <= 300
