"""Smoke tests of the benchmark scripts: each runs end to end in a subprocess at tiny sizes, JSON checked.

The scripts run on the toy envs (tests/run_with_toys.py registers them) or, for the Brax comparison, on Brax's
inverted_pendulum; the GPU sizes are their defaults (benchmarks/gpu/gpu_*.sh)."""

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

import tiny

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"  # the benchmarks a user runs
HARNESS = BENCH / "gpu"  # the harness of 10-minute GPU calls (campaign.py, gpu_*.sh, QUEUE.md)
TINY_AGENT = tiny.flags("--agent.actor-hidden", "--agent.critic-hidden", "--agent.n-quantiles")
TINY_LOOP = [*tiny.flags("--loop.steps-per-chunk", "--loop.learning-starts", "--loop.num-eval-envs"),
             "--buffer.capacity", "2000"]


def env_vars():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("TQC_JAX_COMPILE_CACHE", "off")
    return env


def run(script, *args, toys=True, timeout=900):  # timeout: only a guard against a hung script
    cmd = [sys.executable] + ([str(ROOT / "tests" / "run_with_toys.py")] if toys else []) + [str(BENCH / script if (BENCH / script).exists() else HARNESS / script)]
    proc = subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=timeout,
                          env=env_vars(), cwd=str(ROOT))
    assert proc.returncode == 0, f"{script} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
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


def test_program_size_counts_ops_by_hand():
    """One operation per line that starts with `dialect.op` (after an optional `%x = ` and quote), nested regions
    included: func.func, stablehlo.add, the while, the compare and return in its first region, the return in its
    second, func.call = 7; `module`, block labels, `return` and an unprefixed `call` are not operations here."""
    sys.path.insert(0, str(BENCH))
    from program_size import count_ops

    text = """module @jit_f {
  func.func public @main(%arg0: tensor<f32>) -> tensor<f32> {
    %0 = stablehlo.add %arg0, %arg0 : tensor<f32>
    %1 = "stablehlo.while"(%0) ({
    ^bb0(%a: tensor<f32>):
      %c = stablehlo.compare  LT, %a, %a : (tensor<f32>, tensor<f32>) -> tensor<i1>
      stablehlo.return %c : tensor<i1>
    }, {
    ^bb0(%a: tensor<f32>):
      stablehlo.return %a : tensor<f32>
    }) : (tensor<f32>) -> tensor<f32>
    %2 = call @g(%1) : (tensor<f32>) -> tensor<f32>
    %3 = func.call @g(%2) : (tensor<f32>) -> tensor<f32>
    return %3 : tensor<f32>
  }
}"""
    assert count_ops(text) == {"ops": 7, "while": 1, "case": 0, "if": 0, "call": 1}


@pytest.mark.slow
def test_program_size(tmp_path):
    """The script end to end on the toy goal env (this checkout): programs lowered and compiled, parts, a small
    real run timed; the JSON and the table written."""
    out = tmp_path / "ps.json"
    run("program_size.py", "--env", "toy_point_goal", "--run-envs", 4, "--run-steps", 3, "--run-batch", 8,
        "--run-capacity", 200, "--repeats", 2, "--out", out, "--", *TINY_AGENT, *TINY_LOOP, "--loop.num-envs", 4,
        "--loop.batch-size", 16)
    res = json.loads(out.read_text())
    [row] = res["checkouts"]
    assert set(row["programs"]) == {"init", "chunk"}  # one program with the evaluation inside, and init
    assert all(p["ops"] > 0 and p["compile_s"] > 0 for p in row["programs"].values())
    assert row["parts"]["env step (vectorised)"] > 0 and row["run"]["env_steps_per_s"] > 0
    assert len(row["run"]["all_chunk_ms"]) == len(row["run"]["all_evaluate_ms"]) == 2
    assert "| chunk |" in out.with_suffix(".md").read_text()


@pytest.mark.slow
def test_bench_update(tmp_path):
    run("bench_update.py", "--env", "toy_point_goal", "--batches", 16, "--updates", 2, "--repeats", 1,
        "--out", tmp_path / "u.json", "--", *TINY_AGENT)
    res = json.loads((tmp_path / "u.json").read_text())
    assert [r["variant"] for r in res["rows"]] == ["default", "top_k", "bf16", "top_k+bf16", "tf32", "highest"]
    assert all(r["updates_per_s"] > 0 and r["batch"] == 16 for r in res["rows"])
    mp = res["matmul_precision"]
    assert mp["highest"] < 1e-5 and mp["bfloat16_inputs"] > 1e-3 and isinstance(mp["default_is_reduced"], bool)
    assert "| top_k+bf16 | 16 |" in res["markdown"]


@pytest.mark.slow
def test_time_to_solve_here_and_other_checkout(tmp_path):
    out = tmp_path / "tts.json"
    train = ["--", *TINY_AGENT, *TINY_LOOP, "--loop.num-envs", "4", "--loop.batch-size", "32",
             "--loop.grad-updates-per-step", "1", "--loop.eval-every", "100", "--total-steps", "100000"]
    # Threshold 0: the first evaluation reaches it, so the stop is deterministic. --max-minutes only guards
    # against a hung run (it is counted from the start, compilation included, and a slow machine must not hit it).
    run("time_to_solve.py", "--env", "toy_point_goal", "--threshold", 0.0, "--max-minutes", 9,
        "--run-dir", tmp_path / "new", "--out", out, *train)
    # An "older checkout": a scripts/train.py of its own (here a link to tests/scripts/train_cli.py, this one's CLI
    # with the toy envs registered).
    old = tmp_path / "oldrev"
    (old / "scripts").mkdir(parents=True)
    (old / "scripts" / "train.py").symlink_to(ROOT / "tests" / "scripts" / "train_cli.py")
    (old / "REVISION").write_text("fake0001\n")
    run("time_to_solve.py", "--env", "toy_point_goal", "--threshold", 0.0, "--max-minutes", 9, "--code", old,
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
    # this checkout's row splits the time to the threshold into startup / compile / training; the old one's cannot
    assert 0 < new["startup_seconds"] < new["first_chunk_seconds"] and "startup_seconds" not in old_row
    table = subprocess.run([sys.executable, str(BENCH / "time_to_solve.py"), "--table", str(out)], capture_output=True,
                           text=True, env=env_vars(), timeout=300, cwd=str(ROOT))
    assert table.returncode == 0 and table.stdout.count("\n| ") == 2 and "| yes | 100 |" in table.stdout


@pytest.mark.slow
def test_startup_benchmark_against_a_baseline_checkout(tmp_path):
    """benchmarks/startup.py with a stand-in baseline (this checkout's CLI behind its own scripts/train.py): every
    launch stopped at its start line, this checkout's phases read from its own start line, the table written."""
    base = tmp_path / "base"
    (base / "scripts").mkdir(parents=True)
    (base / "scripts" / "train.py").write_text(
        f"import sys\nsys.path[:0] = [{str(ROOT)!r}]\nfrom tqc_jax.cli.main import train_main\nsys.exit(train_main())\n")
    (base / "REVISION").write_text("fake0002\n")
    out = tmp_path / "startup.json"
    run("startup.py", "--env", "inverted_pendulum", "--repeats", 1, "--modes", "warm", "--baseline", base, "--out", out,
        toys=False)
    res = json.loads(out.read_text())
    assert res["baseline_rev"] == "fake0002" and res["modes"] == ["warm"]
    for code in ("baseline", "this"):
        assert len(res["results"][code]["warm"]["runs"]) == 1 and res["results"][code]["warm"]["median"] > 0
    phases = res["results"]["this"]["warm_phases"]
    assert {"total", "imports", "arguments", "backend", "env and program"} <= set(phases)
    assert res["ratio"]["warm"] > 0 and "| warm |" in out.with_suffix(".md").read_text()


def test_time_to_solve_rejects_unknown_env_threshold(tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH / "time_to_solve.py"), "--env", "inverted_pendulum",
                           "--out", str(tmp_path / "x.json")], capture_output=True, text=True, env=env_vars(), timeout=300)
    assert proc.returncode == 2 and "--threshold is needed for inverted_pendulum" in proc.stderr
    assert not (tmp_path / "x.json").exists()


@pytest.mark.slow
def test_sweep_presets(tmp_path):
    # --max-env-steps ends each point; the time limit per point is far above what it takes, so a slow machine
    # does not stop a point early.
    run("sweep_presets.py", "--envs", "toy_point_goal", "--points", "4x32x1", "4x16x4", "--minutes-per-point", 8,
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
                          capture_output=True, text=True, env=env_vars(), timeout=300)
    assert proc.returncode == 2 and "is not NUM_ENVSxBATCHxUPDATES" in proc.stderr
    proc = subprocess.run([sys.executable, str(BENCH / "sweep_presets.py"), "--", "--loop.batch_size", "8"],
                          capture_output=True, text=True, env=env_vars(), timeout=300)
    assert proc.returncode == 2 and "--loop.batch-size after -- is set by this script itself" in proc.stderr
    proc = subprocess.run([sys.executable, str(BENCH / "time_to_solve.py"), "--", "--max-minutes", "3"],
                          capture_output=True, text=True, env=env_vars(), timeout=300)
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
    folder = BENCH if (BENCH / f"{name}.py").exists() else HARNESS
    sys.path.insert(0, str(folder))
    try:
        import importlib

        return importlib.import_module(name)
    finally:
        sys.path.remove(str(folder))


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


@pytest.mark.slow  # trains MJX inverted_pendulum and PointMaze_UMaze, then evaluates in the original env
def test_campaign_run_and_collect(tmp_path):
    # Two tasks at once (one with 2 vmapped seeds) within a budget, then the tables, figure and an
    # original-env check from what came back. Both tasks end at their --total-steps: the budget (and so each
    # task's --max-minutes) only guards against a hung run, far above what a slow machine needs.
    maze = ("PointMaze_UMaze:2:--num-envs 8 --total-steps 800 --loop.learning-starts 200 --loop.batch-size 32 "
            "--loop.grad-updates-per-step 1 --loop.steps-per-chunk 25 --loop.eval-every 400 --loop.num-eval-envs 4 "
            "--agent.actor-hidden 16 --agent.critic-hidden 16 --buffer.capacity 4000 --log.no-tensorboard")
    pend = "inverted_pendulum:1:--total-steps 400 --loop.eval-every 200 --log.no-tensorboard"
    out = tmp_path / "out"
    run("campaign.py", "run", "--budget-s", 1500, "--startup-s", 30, "--finish-s", 60, "--out", out,
        "--runs-dir", tmp_path / "runs", maze, pend, toys=False, timeout=1800)
    files = sorted(p.name for p in out.iterdir())
    assert files == ["PointMaze_UMaze.log", "campaign.json", "campaign.log", "inverted_pendulum.log", "runs.tgz"]
    plan = json.loads((out / "campaign.json").read_text())
    maze_res, pend_res = plan["results"]
    assert maze_res["metric"] == "eval_success" and maze_res["threshold"] == 0.95 and len(maze_res["seeds"]) == 2
    assert [s["seed"] for s in maze_res["seeds"]] == [0, 1] and maze_res["env_steps"]["mean"] == 800
    assert all(s["compile_chunk_s"] > 0 and s["curve"]["steps"] == [400, 800] for s in maze_res["seeds"])
    assert pend_res["metric"] == "eval_return" and pend_res["threshold"] is None
    run("campaign.py", "collect", "--from", out, "--docs", tmp_path / "docs", "--original-episodes", 2,
        toys=False)
    md = (tmp_path / "docs" / "campaign.md").read_text()
    assert "| PointMaze_UMaze | 2 | 0.95 |" in md and "original env success" in md
    assert (tmp_path / "docs" / "campaign.png").is_file()
    collected = json.loads((tmp_path / "docs" / "campaign.json").read_text())
    assert collected["results"][0]["original_env"]["episodes"] == 2
    # Bad input is one line, exit 2, nothing started.
    bad = subprocess.run([sys.executable, str(HARNESS / "campaign.py"), "run", "--out", tmp_path / "o2",
                          "FetchPush:zero"], capture_output=True, text=True, env=env_vars())
    assert bad.returncode == 2 and bad.stderr.strip() == "error: task 'FetchPush:zero': the seed count 'zero' is not an integer"


def _metrics_file(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_campaign_curves_from_metrics_files(tmp_path):
    # Hand-made history: chunks of 100 env steps; the chunks ending at 300 and 500 evaluate (and take longer);
    # a final evaluation row without wall_time, as a run stopped by --max-minutes writes it. The logger's run_time
    # runs 8 s behind the run's wall_time (compilation before the logger opened), so the final row is at 13 + 8 s.
    rows = [{"step": 100, "time": 1000.0, "run_time": 2.0, "env_steps": 100, "wall_time": 10.0},
            {"step": 200, "time": 1002.0, "run_time": 4.0, "env_steps": 200, "wall_time": 12.0},
            {"step": 300, "time": 1005.0, "run_time": 7.0, "env_steps": 300, "wall_time": 15.0, "eval_success": 0.5},
            {"step": 400, "time": 1007.0, "run_time": 9.0, "env_steps": 400, "wall_time": 17.0},
            {"step": 500, "time": 1010.0, "run_time": 12.0, "env_steps": 500, "wall_time": 20.0, "eval_success": 0.96},
            {"step": 500, "time": 1011.0, "run_time": 13.0, "eval_success": 0.97}]
    push = _metrics_file(tmp_path / "push.jsonl", rows)
    slow = _metrics_file(tmp_path / "slide.jsonl", [dict(r, eval_success=0.1) if "eval_success" in r else r for r in rows])
    docs = tmp_path / "docs"
    run("campaign.py", "curves", "--docs", docs, f"FetchPush (one seed)={push}", f"FetchSlide={slow}", toys=False)
    md = (docs / "curves.md").read_text().splitlines()
    # Threshold 0.95 first met at 500 env steps, 20 s; steady chunks (no evaluation): 200 - 100 and 400 - 300,
    # 2 s each for 100 env steps: 50 env steps/s; the first chunk ended at 10 s; 3 evaluations, the last 0.97.
    assert md[2] == "| FetchPush (one seed) | 0.95 | yes | 500 | 20.0 s | 0.970 | 500 | 21.0 s | 10.0 s | 50 | 3 |"
    assert md[3] == "| FetchSlide | 0.8 | no | - | - | 0.100 | 500 | 21.0 s | 10.0 s | 50 | 3 |"
    for name in ("FetchPush_one_seed.png", "FetchSlide.png", "curves.png"):
        assert (docs / name).stat().st_size > 10_000, name
    res = json.loads((docs / "curves.json").read_text())["results"]
    assert res[0]["seeds"][0]["curve"]["clock"] == [15.0, 20.0, 21.0]
    mod = _import_bench("campaign")
    assert [mod.name_threshold(n) for n in ("FetchPickAndPlace (shared)", "PointMaze_Large", "PointMaze_UMaze", "ant")] \
        == [0.90, 0.90, 0.95, None]
    # Bad input: one line, exit 2, nothing written.
    for spec, msg in ((str(push), "expected NAME=METRICS.jsonl"), (f"x={tmp_path / 'none.jsonl'}", "is not a file")):
        bad = subprocess.run([sys.executable, str(HARNESS / "campaign.py"), "curves", "--docs", str(tmp_path / "d2"), spec],
                             capture_output=True, text=True, env=env_vars())
        assert bad.returncode == 2 and msg in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "d2").exists()


def test_campaign_task_names_and_refusals():
    mod = _import_bench("campaign")
    tqc, sac = mod.Task.parse("playground:CheetahRun:3:--algo tqc"), mod.Task.parse("playground:CheetahRun:3:--algo=sac")
    assert (tqc.env, tqc.num_seeds, tqc.algo, sac.algo) == ("playground:CheetahRun", 3, "tqc", "sac")
    assert mod._names([tqc, sac, mod.Task.parse("FetchPush:3"), mod.Task.parse("FetchPush")]) == [
        "playground_CheetahRun-tqc", "playground_CheetahRun-sac", "FetchPush", "FetchPush-2"]
    with pytest.raises(mod.CampaignError, match="--resume is set by the campaign.*continue a run with --resume-from"):
        mod.Task.parse("FetchSlide:1:--resume runs/x")


def _fake_run(run_dir, steps):
    for s in steps:
        (run_dir / "checkpoints" / str(s)).mkdir(parents=True)
        (run_dir / "checkpoints" / str(s) / "state.bin").write_bytes(os.urandom(3000))  # incompressible
    for d in ("policy", "tb"):
        (run_dir / d).mkdir()
        (run_dir / d / "x.bin").write_bytes(os.urandom(500))
    (run_dir / "config.json").write_text("{}")
    (run_dir / "metrics.jsonl").write_text('{"step": 1}\n')


def test_campaign_archive_parts_carry_and_resume_unpack(tmp_path, monkeypatch):
    mod = _import_bench("campaign")
    runs, out = tmp_path / "runs", tmp_path / "out"
    out.mkdir()
    _fake_run(runs / "FetchSlide", [100, 200])
    (runs / "PointMaze_UMaze").mkdir(parents=True)  # a run without checkpoints
    (runs / "PointMaze_UMaze" / "metrics.jsonl").write_text('{"step": 1}\n')
    monkeypatch.setattr(mod, "PART_BYTES", 1500)
    with pytest.raises(mod.CampaignError, match="more than the 2 files left"):
        mod.archive(runs, out, keep_checkpoints=True, max_parts=2)
    with pytest.raises(mod.CampaignError, match="left of the output limit"):
        mod.archive(runs, out, keep_checkpoints=True, max_parts=8, max_bytes=2000)
    assert not list(out.iterdir())  # a refused archive writes nothing
    parts = mod.archive(runs, out, keep_checkpoints=True, max_parts=8)
    sizes = [p.stat().st_size for p in parts]  # ~4.5 kB of incompressible bytes (+ tar headers) in 1500-byte parts
    assert [p.name for p in parts] == [f"runs.tgz.part{i:02d}" for i in range(len(parts))] and len(parts) >= 3
    assert set(sizes[:-1]) == {1500} and 0 < sizes[-1] <= 1500
    back = mod.unpack(out, tmp_path / "back") / "FetchSlide"
    assert sorted(p.name for p in (back / "checkpoints").iterdir()) == ["200"]  # only the newest
    assert (back / "checkpoints" / "200" / "state.bin").read_bytes() == (runs / "FetchSlide/checkpoints/200/state.bin").read_bytes()
    # carry: only what a resume needs, from the parts as they came back
    assert mod.main(["carry", "--from", str(out), "--to", str(tmp_path / "carry")]) == 0
    carried = mod.unpack(tmp_path / "carry", tmp_path / "c") / "FetchSlide"
    assert sorted(p.name for p in carried.rglob("*") if p.is_file()) == ["config.json", "metrics.jsonl", "state.bin"]
    assert not (tmp_path / "c" / "runs" / "PointMaze_UMaze").exists()
    with pytest.raises(mod.CampaignError, match="--only FetchPush: no such run dir"):
        mod.carry(mod.argparse.Namespace(**{"from": str(out), "to": str(tmp_path / "carry2"), "only": ["FetchPush"],
                                            "wheels": []}))
    # --resume-from: every archived run must match a task; the matching ones land in the runs dir
    with pytest.raises(mod.CampaignError, match=r"run dirs \['FetchSlide'\] match no task"):
        mod.unpack_for_resume(tmp_path / "carry", tmp_path / "r1", ["FetchPush"])
    (tmp_path / "r2").mkdir()
    assert mod.unpack_for_resume(tmp_path / "carry", tmp_path / "r2", ["FetchSlide", "FetchPush"]) == ["FetchSlide"]
    assert mod.has_checkpoint(tmp_path / "r2" / "FetchSlide")
    with pytest.raises(mod.CampaignError, match="hold no checkpoint"):
        mod.unpack_for_resume(out, tmp_path / "r3", ["FetchSlide", "PointMaze_UMaze"])


@pytest.mark.slow  # two campaign calls of a tiny PointMaze run (each compiles its programs)
def test_campaign_continues_a_run_from_the_carried_archive(tmp_path):
    # The queue's procedure for a task that needs several calls (benchmarks/gpu/QUEUE.md): call 1 with
    # --keep-checkpoints; `carry` the parts that came back into a folder; call 2 with --resume-from it and the same
    # task spec: the run continues from its checkpoint and its metrics go on from where call 1 stopped.
    maze = ("PointMaze_UMaze:2:--num-envs 8 --total-steps {} --loop.learning-starts 200 --loop.batch-size 32 "
            "--loop.grad-updates-per-step 1 --loop.steps-per-chunk 25 --loop.eval-every 400 --loop.num-eval-envs 4 "
            "--agent.actor-hidden 16 --agent.critic-hidden 16 --buffer.capacity 4000 --log.no-tensorboard")
    budget = ["--budget-s", 400, "--startup-s", 30, "--finish-s", 60, "--keep-checkpoints"]
    run("campaign.py", "run", *budget, "--out", tmp_path / "c1", "--runs-dir", tmp_path / "r1", maze.format(800),
        toys=False, timeout=600)
    run("campaign.py", "carry", "--from", tmp_path / "c1", "--to", tmp_path / "carry", toys=False)
    run("campaign.py", "run", *budget, "--resume-from", tmp_path / "carry", "--out", tmp_path / "c2",
        "--runs-dir", tmp_path / "r2", maze.format(1200), toys=False, timeout=600)
    plan = json.loads((tmp_path / "c2" / "campaign.json").read_text())
    assert plan["tasks"][0]["resumed"] and "--resume" in plan["tasks"][0]["command"]
    res = plan["results"][0]
    for s in res["seeds"]:
        assert s["curve"]["steps"] == [400, 800, 1200] and s["env_steps"] == 1200
        assert s["curve"]["since_launch"][:2] == [None, None] and s["curve"]["since_launch"][2] > 0  # call 1's rows
    rows = [json.loads(line) for line in (tmp_path / "r2/PointMaze_UMaze/seed_0/metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == sorted(r["step"] for r in rows) and rows[-1]["step"] == 1200
    # The archive of call 2 holds the continued run (newest checkpoint only) for a third call.
    back = _import_bench("campaign").unpack(tmp_path / "c2", tmp_path / "back") / "PointMaze_UMaze"
    assert sorted(p.name for p in (back / "checkpoints").iterdir()) == ["1200"]
    run("campaign.py", "collect", "--from", tmp_path / "c2", "--docs", tmp_path / "docs", "--policies",
        tmp_path / "policies", toys=False)
    assert (tmp_path / "policies" / "PointMaze_UMaze" / "actor.npz").is_file()
    assert (tmp_path / "docs" / "PointMaze_UMaze.png").is_file() and (tmp_path / "docs" / "campaign.png").is_file()


def test_campaign_pack_leaves_out_finished_runs_checkpoints(tmp_path):
    # A grid folder: one finished cell (summary at its config's total_steps), one stopped cell. `pack` keeps the
    # stopped cell's newest checkpoint only, and every cell's other files.
    mod = _import_bench("campaign")
    grid = tmp_path / "grid" / "ant" / "cells"
    for cell, steps, total in (("tqc", 5000, 5000), ("sac", 2000, 5000)):
        _fake_run(grid / cell, [steps // 2, steps])
        (grid / cell / "config.json").write_text(json.dumps({"train": {"loop": {"total_steps": total}}}))
        (grid / cell / "summary.json").write_text(json.dumps({"env_steps": steps}))
    assert mod.finished(grid / "tqc") and not mod.finished(grid / "sac")
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.log").write_text("log\n")
    assert mod.main(["pack", str(tmp_path / "grid"), "--name", "grid", "--keep-checkpoints", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["grid.log", "grid.tgz"]
    with tarfile.open(out / "grid.tgz") as tar:
        names = set(tar.getnames())
    assert "grid/ant/cells/sac/checkpoints/2000/state.bin" in names and "grid/ant/cells/tqc/summary.json" in names
    assert not any("/sac/checkpoints/1000" in n or "/tqc/checkpoints/" in n for n in names)
    assert "grid/ant/cells/tqc/policy/x.bin" in names  # a finished cell keeps its policy and logs
