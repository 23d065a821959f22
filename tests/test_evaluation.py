"""The library evaluators (tqc_jax/analysis/evaluation.py), which scripts/evaluate.py and benchmarks/gpu/campaign.py
call: the original-env evaluation is `run_episode` repeated, and its statistics are the ones worked out here."""

import math
from pathlib import Path

import numpy as np
import pytest

from tqc_jax.analysis.evaluation import EvalError, env_name_for, episode_stats, evaluate_gym, gym_id, make_gym
from tqc_jax.run.policy import load_policy, run_episode

MAZE = Path(__file__).resolve().parents[1] / "policies" / "PointMaze_UMaze"


def test_episode_stats_by_hand():
    # returns 1, 2, 3, 6: mean 3, variance (4 + 1 + 0 + 9) / 4 = 3.5; successes 1, 1, 0, 1: p = 0.75, standard
    # error sqrt(0.75 * 0.25 / 4) = sqrt(0.046875).
    s = episode_stats(np.array([1.0, 2.0, 3.0, 6.0]), np.array([10, 20, 30, 40]), np.array([1.0, 1.0, 0.0, 1.0]))
    assert s["return_mean"] == 3.0 and s["length_mean"] == 25.0 and s["success_rate"] == 0.75
    assert math.isclose(s["return_std"], math.sqrt(3.5), rel_tol=1e-12)  # numpy's and math's sqrt paths
    assert math.isclose(s["success_stderr"], math.sqrt(0.046875), rel_tol=1e-12)
    assert "success_rate" not in episode_stats(np.array([1.0]), np.array([1]), None)


def test_gym_evaluation_is_run_episode_repeated():
    """Episode i reset with seed + i, each one `run_episode` (the same program on the same inputs in this
    process: the numbers are equal, not close)."""
    policy = load_policy(MAZE)
    res = evaluate_gym(policy, "PointMaze_UMaze", episodes=3, seed=7)
    env = make_gym("PointMaze_UMaze")
    try:
        episodes = [run_episode(env, policy, seed=7 + i) for i in range(3)]
    finally:
        env.close()
    assert all("success" in e for e in episodes)  # PointMaze reports `success`, not `is_success`
    want = episode_stats(np.array([e["return"] for e in episodes]), np.array([e["length"] for e in episodes]),
                         np.array([e["success"] for e in episodes]))
    assert res == dict(want, backend="gym", env="PointMaze_UMaze-v3", episodes=3, policy=str(MAZE))


def test_a_video_is_written_or_the_reason_is_said(tmp_path, capsys):
    """With a GL context: episode 0's frames (its reset and every step) as a GIF; without one, a warning line and
    no video. Either way the episodes are those of the evaluation without a video."""
    policy = load_policy(MAZE)
    plain = evaluate_gym(policy, "PointMaze_UMaze", episodes=2, seed=3)
    res = evaluate_gym(policy, "PointMaze_UMaze", episodes=2, seed=3, video=tmp_path / "v.gif", width=64, height=48)
    assert {k: v for k, v in res.items() if k != "video"} == plain
    if "video" not in res:
        assert "warning: cannot render" in capsys.readouterr().err
        assert not (tmp_path / "v.gif").exists()
        return
    from PIL import Image

    env = make_gym("PointMaze_UMaze")
    length = run_episode(env, policy, seed=3)["length"]
    env.close()
    # Pillow's GIF writer merges identical consecutive frames into one of their summed duration (a ball at rest
    # at the goal), so the episode's 1 + length frames show as the GIF's total duration at 25 fps (40 ms each).
    with Image.open(res["video"]) as gif:
        assert gif.size == (64, 48) and 1 <= gif.n_frames <= 1 + length
        total = 0
        for i in range(gif.n_frames):
            gif.seek(i)
            total += gif.info["duration"]
    assert total == 40 * (1 + length)


def test_env_names_for_the_original_envs():
    assert gym_id("FetchPushDense") == "FetchPushDense-v4" and gym_id("hopper") == "Hopper-v5"
    with pytest.raises(EvalError, match="no original Gymnasium env is known for 'RiskyPointMaze'; known: FetchPickAndPlace"):
        gym_id("RiskyPointMaze")
    assert issubclass(EvalError, ValueError)  # a library caller's ValueError
    # "FetchReach-v4" is what a policy trained on the host-env path records as its env
    assert env_name_for("FetchReach-v4", "gym") == "FetchReach" and env_name_for("FetchReach-v4", "mjx") == "FetchReach-v4"
    assert env_name_for("PointMaze_UMaze", "gym") == "PointMaze_UMaze" and env_name_for(None, "gym") is None
