"""Smoke tests of the benchmark scripts: each runs end to end in a subprocess at tiny sizes, JSON checked.

The scripts run on the toy envs (tests/run_with_toys.py registers them) or, for the Brax comparison, on Brax's
inverted_pendulum; the GPU sizes are their defaults (benchmarks/gpu_*.sh)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
TINY_AGENT = ["--agent.actor-hidden", "16", "--agent.critic-hidden", "16", "--agent.n-quantiles", "5"]
TINY_LOOP = ["--loop.steps-per-chunk", "25", "--loop.learning-starts", "40", "--loop.num-eval-envs", "4",
             "--buffer.capacity", "2000"]


def env_vars():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("TQC_JAX_COMPILE_CACHE", "off")
    return env


def run(script, *args, toys=True, timeout=300):
    cmd = [sys.executable] + ([str(ROOT / "tests" / "run_with_toys.py")] if toys else []) + [str(BENCH / script)]
    proc = subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=timeout,
                          env=env_vars(), cwd=str(ROOT))
    assert proc.returncode == 0, f"{script} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def test_profile_loop(tmp_path):
    sizes = ["--env", "toy_point_goal", "--num-envs", 4, "--batch-size", 32, "--updates", 2, "--steps", 5,
             "--eval-envs", 4, "--capacity", 400, "--repeats", 2]
    run("profile_loop.py", *sizes, "--compile-only", "--out", tmp_path / "c.json", "--", *TINY_AGENT)
    first = json.loads((tmp_path / "c.json").read_text())
    assert first["compile_only"] and set(first["parts"]) == {"chunk", "env", "insert", "sampling", "updates"}
    run("profile_loop.py", *sizes, "--compile-from", tmp_path / "c.json", "--trace", tmp_path / "trace",
        "--out", tmp_path / "p.json", "--", *TINY_AGENT)
    res = json.loads((tmp_path / "p.json").read_text())
    parts = res["parts"]
    assert set(parts) == {"chunk", "env", "insert", "sampling", "updates", "rest", "evaluate", "host", "logger"}
    for name in ("chunk", "env", "insert", "sampling", "updates", "evaluate", "host", "logger"):
        assert parts[name]["ms"] > 0 and len(parts[name]["all_ms"]) == 2, name
    for name in ("chunk", "env", "insert", "sampling", "updates"):
        assert parts[name]["compile_s"] == first["parts"][name]["compile_s"] and parts[name]["load_s"] > 0
    assert parts["evaluate"]["compile_s"] is None  # the chunk's program, training off: compiled with the chunk
    assert parts["chunk"]["share_of_chunk"] == 1.0 and parts["env"]["calls_per_chunk"] == 5
    assert res["agent"]["actor_hidden"] == [16] and res["num_envs"] == 4 and res["steps_per_chunk"] == 5
    md = (tmp_path / "p.md").read_text()
    assert "| updates |" in md and "share of the chunk" in md and md == res["markdown"]
    assert any((tmp_path / "trace").rglob("*.xplane.pb"))


def test_bench_update(tmp_path):
    run("bench_update.py", "--env", "toy_point_goal", "--batches", 16, "--updates", 2, "--repeats", 1,
        "--out", tmp_path / "u.json", "--", *TINY_AGENT)
    res = json.loads((tmp_path / "u.json").read_text())
    assert [r["variant"] for r in res["rows"]] == ["default", "top_k", "bf16", "top_k+bf16", "tf32", "highest"]
    assert all(r["updates_per_s"] > 0 and r["batch"] == 16 for r in res["rows"])
    mp = res["matmul_precision"]
    assert mp["highest"] < 1e-5 and mp["bfloat16_inputs"] > 1e-3 and isinstance(mp["default_is_reduced"], bool)
    assert "| top_k+bf16 | 16 |" in res["markdown"]


def test_time_to_solve_here_and_other_checkout(tmp_path):
    out = tmp_path / "tts.json"
    train = ["--", *TINY_AGENT, *TINY_LOOP, "--loop.num-envs", "4", "--loop.batch-size", "32",
             "--loop.grad-updates-per-step", "1", "--loop.eval-every", "100", "--total-steps", "100000"]
    # Threshold 0: the first evaluation reaches it, so the stop is deterministic.
    run("time_to_solve.py", "--env", "toy_point_goal", "--threshold", 0.0, "--max-minutes", 2,
        "--run-dir", tmp_path / "new", "--out", out, *train)
    # An "older checkout": a scripts/train.py of its own (here this one's CLI with the toy envs registered).
    old = tmp_path / "oldrev"
    (old / "scripts").mkdir(parents=True)
    (old / "scripts" / "train.py").write_text(
        f"import sys\nsys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests')!r}]\n"
        "from envs.registry import register\nregister('toy_point_goal', 'toy_envs', 'PointGoalEnv')\n"
        "from tqc_jax.cli import train_main\nsys.exit(train_main())\n")
    (old / "REVISION").write_text("fake0001\n")
    run("time_to_solve.py", "--env", "toy_point_goal", "--threshold", 0.0, "--max-minutes", 2, "--code", old,
        "--run-dir", tmp_path / "old", "--out", out, *train)
    rows = json.loads(out.read_text())
    assert len(rows) == 2
    for row in rows:
        for k in ("env", "threshold", "seconds_to_threshold", "env_steps_to_threshold", "compile_seconds", "card",
                  "date", "command", "git_rev"):
            assert k in row, k
        assert row["reached"] and row["env_steps_to_threshold"] == 100 and row["metric"] == "eval_success"
        assert 0 < row["first_chunk_seconds"] <= row["seconds_to_threshold"]
    new, old_row = rows
    assert new["code"] == "this checkout" and new["compile_seconds"] > 0 and set(new["compile_times"]) == {"chunk"}
    assert old_row["git_rev"] == "fake0001" and old_row["compile_seconds"] is None and old_row["exit_status"] == 0
    assert old_row["env_steps_total"] < 100_000  # stopped at the threshold, not run to --total-steps


def test_time_to_solve_rejects_unknown_env_threshold(tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH / "time_to_solve.py"), "--env", "inverted_pendulum",
                           "--out", str(tmp_path / "x.json")], capture_output=True, text=True, env=env_vars(), timeout=120)
    assert proc.returncode == 2 and "--threshold is needed for inverted_pendulum" in proc.stderr
    assert not (tmp_path / "x.json").exists()


def test_sweep_presets(tmp_path):
    run("sweep_presets.py", "--envs", "toy_point_goal", "--points", "4x32x1", "4x16x4", "--minutes-per-point", 0.5,
        "--eval-every", 100, "--max-env-steps", 300, "--out", tmp_path / "s.json", "--", *TINY_AGENT, *TINY_LOOP)
    res = json.loads((tmp_path / "s.json").read_text())
    rows = res["envs"]["toy_point_goal"]
    assert [(r["num_envs"], r["batch_size"], r["updates_per_step"], r["utd"]) for r in rows] == [(4, 32, 1, 8.0), (4, 16, 4, 16.0)]
    for r in rows:
        assert r["env_steps"] == 300 and r["env_steps_per_s"] > 0 and r["metric"] == "eval_success"
        assert set(r["to_threshold"]) == {"0.5", "0.95"} and len(r["curve"]) == 3
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_sweep_rejects_bad_point(tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH / "sweep_presets.py"), "--points", "2048x4096"],
                          capture_output=True, text=True, env=env_vars(), timeout=120)
    assert proc.returncode == 2 and "is not NUM_ENVSxBATCHxUPDATES" in proc.stderr
    proc = subprocess.run([sys.executable, str(BENCH / "sweep_presets.py"), "--", "--loop.batch_size", "8"],
                          capture_output=True, text=True, env=env_vars(), timeout=120)
    assert proc.returncode == 2 and "--loop.batch-size after -- is set by this script itself" in proc.stderr
    proc = subprocess.run([sys.executable, str(BENCH / "time_to_solve.py"), "--", "--max-minutes", "3"],
                          capture_output=True, text=True, env=env_vars(), timeout=120)
    assert proc.returncode == 2 and "--max-minutes after -- is not a config flag" in proc.stderr


@pytest.mark.slow  # Brax compiles the MJX pendulum 3 times (~40 s on 2 cores)
def test_brax_sac_compare_runs_brax_through_the_shim(tmp_path):
    run("brax_sac_compare.py", "--envs", "inverted_pendulum", "--algos", "brax_sac", "--num-envs", 2,
        "--batch-size", 8, "--updates", 1, "--hidden", 8, "--capacity", 1000, "--learning-starts", 8,
        "--episode-length", 10, "--eval-every", 20, "--eval-envs", 1, "--budget-s", 1, "--max-env-steps", 40,
        "--out", tmp_path / "b.json", toys=False)
    res = json.loads((tmp_path / "b.json").read_text())
    assert res["device_put_replicated"].startswith("shim")
    r = res["envs"]["inverted_pendulum"]["runs"]["brax_sac"]
    assert "error" not in r and r["curve"] and set(r["curve"][0]) == {"seconds", "env_steps", "eval_return"}
    assert "| inverted_pendulum | brax_sac |" in res["markdown"]


def _import_bench(name):
    sys.path.insert(0, str(BENCH))
    try:
        import importlib

        return importlib.import_module(name)
    finally:
        sys.path.remove(str(BENCH))


def test_brax_compare_shim_matches_the_pmap_layout():
    import jax
    import numpy as np

    mod = _import_bench("brax_sac_compare")
    tree = {"a": np.arange(3.0), "b": {"c": np.float32(2.0)}}
    out = mod.device_put_replicated(tree, jax.local_devices()[:1])
    assert out["a"].shape == (1, 3) and out["b"]["c"].shape == (1,)
    np.testing.assert_array_equal(jax.pmap(lambda t: t["a"] * t["b"]["c"])(out), [[0.0, 2.0, 4.0]])


def test_brax_compare_configs_and_summary():
    mod = _import_bench("brax_sac_compare")
    import argparse

    args = argparse.Namespace(hidden=[32, 32], lr=1e-3, gamma=0.97, tau=0.01, num_envs=8, batch_size=64, updates=2,
                              learning_starts=16, max_env_steps=1000, eval_every=100, eval_envs=3, seed=1,
                              capacity=5000, episode_length=50)
    for algo in ("sac", "tqc"):
        cfg = mod.our_config("inverted_pendulum", algo, args, action_size=2)
        a, lp = cfg.agent, cfg.loop
        assert cfg.algo == algo and a.actor_hidden == a.critic_hidden == (32, 32)
        assert (a.actor_lr, a.critic_lr, a.alpha_lr, a.init_alpha, a.gamma, a.tau, a.target_entropy) == (
            1e-3, 1e-3, 3e-4, 1.0, 0.97, 0.01, -1.0)
        assert (lp.num_envs, lp.batch_size, lp.grad_updates_per_step, lp.learning_starts, lp.eval_every,
                lp.num_eval_envs) == (8, 64, 2, 16, 100, 3)
        assert cfg.buffer.capacity == 5000 and cfg.normalizer.enabled and cfg.episode_length == 50

    def curve(points):
        return [{"seconds": t, "env_steps": s, "eval_return": r} for t, s, r in points]

    runs = {"brax_sac": {"curve": curve([(10, 0, 1.0), (20, 100, 2.0), (40, 300, 4.0)])},
            "tqc": {"curve": curve([(15, 200, 3.0), (25, 600, 6.0), (50, 1000, 8.0)])}}
    s = mod.summarize(runs)
    # steady: brax (300 - 100) / (40 - 20) = 10/s (its step-0 evaluation left out), tqc (1000 - 200) / 35 s
    assert runs["brax_sac"]["steady_env_steps_per_s"] == 10.0
    assert abs(runs["tqc"]["steady_env_steps_per_s"] - 800 / 35) < 1e-9
    assert s["equal_seconds"] == 40 and s["at_equal"] == {"brax_sac": 4.0, "tqc": 6.0}
    assert s["at_half"] == {"brax_sac": 2.0, "tqc": 3.0}
    assert abs(s["ratios_vs_brax"]["tqc"]["eval_return_at_equal"] - 1.5) < 1e-9


def test_profile_compile_from_checks_the_configuration(tmp_path):
    mod = _import_bench("profile_loop")
    keys = {"env": "x", "num_envs": 4, "batch_size": 8, "updates_per_step": 1, "steps_per_chunk": 2,
            "num_eval_envs": 1, "agent": {"actor_hidden": [16]}}
    (tmp_path / "c.json").write_text(json.dumps(dict(keys, parts={"chunk": {"compile_s": 80.0}})))
    res = dict(keys, agent={"actor_hidden": (16,)}, parts={"chunk": {"compile_s": 2.0}, "host": {"compile_s": None}})
    mod.use_compile_times(res, str(tmp_path / "c.json"))
    assert res["parts"]["chunk"] == {"compile_s": 80.0, "load_s": 2.0} and res["parts"]["host"]["compile_s"] is None
    with pytest.raises(SystemExit, match="another configuration .batch_size differ"):
        mod.use_compile_times(dict(res, batch_size=16), str(tmp_path / "c.json"))


def test_campaign_run_and_collect(tmp_path):
    # Two tasks at once (one with 2 vmapped seeds) within a budget, then the tables, figure and an
    # original-env check from what came back.
    maze = ("PointMaze_UMaze:2:--num-envs 8 --total-steps 800 --loop.learning-starts 200 --loop.batch-size 32 "
            "--loop.grad-updates-per-step 1 --loop.steps-per-chunk 25 --loop.eval-every 400 --loop.num-eval-envs 4 "
            "--agent.actor-hidden 16 --agent.critic-hidden 16 --buffer.capacity 4000 --log.no-tensorboard")
    pend = "inverted_pendulum:1:--total-steps 400 --loop.eval-every 200 --log.no-tensorboard"
    out = tmp_path / "out"
    run("campaign.py", "run", "--budget-s", 400, "--startup-s", 30, "--finish-s", 60, "--out", out,
        "--runs-dir", tmp_path / "runs", maze, pend, toys=False, timeout=600)
    files = sorted(p.name for p in out.iterdir())
    assert files == ["PointMaze_UMaze.log", "campaign.json", "campaign.log", "inverted_pendulum.log", "runs.tgz"]
    plan = json.loads((out / "campaign.json").read_text())
    maze_res, pend_res = plan["results"]
    assert maze_res["metric"] == "eval_success" and maze_res["threshold"] == 0.95 and len(maze_res["seeds"]) == 2
    assert [s["seed"] for s in maze_res["seeds"]] == [0, 1] and maze_res["env_steps"]["mean"] == 800
    assert all(s["compile_chunk_s"] > 0 and s["curve"]["steps"] == [400, 800] for s in maze_res["seeds"])
    assert pend_res["metric"] == "eval_return" and pend_res["threshold"] is None
    run("campaign.py", "collect", "--from", out, "--docs", tmp_path / "docs", "--original-episodes", 2,
        toys=False, timeout=600)
    md = (tmp_path / "docs" / "campaign.md").read_text()
    assert "| PointMaze_UMaze | 2 | 0.95 |" in md and "original env success" in md
    assert (tmp_path / "docs" / "campaign.png").is_file()
    collected = json.loads((tmp_path / "docs" / "campaign.json").read_text())
    assert collected["results"][0]["original_env"]["episodes"] == 2
    # Bad input is one line, exit 2, nothing started.
    bad = subprocess.run([sys.executable, str(BENCH / "campaign.py"), "run", "--out", tmp_path / "o2",
                          "FetchPush:zero"], capture_output=True, text=True, env=env_vars())
    assert bad.returncode == 2 and bad.stderr.strip() == "error: task 'FetchPush:zero': the seed count 'zero' is not an integer"
