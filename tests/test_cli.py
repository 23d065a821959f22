"""The training CLI end to end on a tiny run, resume, kill-and-resume, and every bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tiny
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

SCRIPTS = Path(__file__).parent / "scripts"
TINY = tiny.args("toy_point_goal", "--loop.eval-every", "200")


def run_cli(*args):
    return train_main(list(TINY) + list(args))


def _snapshot(d: Path):
    return {str(p.relative_to(d)): (p.stat().st_mtime_ns, p.stat().st_size) for p in d.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs") / "run"
    assert run_cli("--total-steps", "400", "--run-dir", str(d), "--checkpoint.every", "200") == 0
    return d


def test_tiny_run_writes_everything(finished_run):
    d = finished_run
    for f in ("config.json", "metrics.csv", "metrics.jsonl", "summary.json", "curve.png",
              "policy/actor.npz", "policy/normalizer.npz", "policy/config.json"):
        assert (d / f).is_file(), f
    assert list((d / "tb").glob("events.out.tfevents.*"))
    assert sorted(int(p.name) for p in (d / "checkpoints").iterdir() if p.name.isdigit()) == [200, 400]
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert summary["env_steps"] == 400 and "eval_success" in summary["final"]
    assert not (d / "config.1.json").exists()
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [100, 200, 300, 400]
    header = (d / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "eval_success" in header and "critic_loss" in header


def test_resume_continues_to_the_same_result(finished_run, tmp_path):
    a = tmp_path / "a"
    assert run_cli("--total-steps", "200", "--run-dir", str(a)) == 0
    assert run_cli("--resume", str(a), "--total-steps", "400") == 0
    ref = [json.loads(line) for line in (finished_run / "metrics.jsonl").read_text().splitlines()]
    got = [json.loads(line) for line in (a / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in got] == [100, 200, 300, 400]
    for k in ("critic_loss", "actor_loss", "alpha", "eval_return", "train_reward"):
        np.testing.assert_allclose([r.get(k, np.nan) for r in got], [r.get(k, np.nan) for r in ref], rtol=1e-5,
                                   err_msg=k)
    pa = np.load(a / "policy" / "actor.npz")
    pb = np.load(finished_run / "policy" / "actor.npz")
    for k in pa.files:
        np.testing.assert_allclose(pa[k], pb[k], rtol=1e-6, atol=1e-7)


def test_kill_and_resume(tmp_path):
    # SIGKILL lands wherever the run is 0.3 s after its second checkpoint (a chunk, a checkpoint write, a log
    # line): the outcome must not depend on where, so the resume target is counted from the newest finished
    # checkpoint found after the kill, not from a step the run was expected to have reached by then.
    from tqc_jax.run.checkpoint import Checkpointer

    d = tmp_path / "killed"
    cmd = [sys.executable, str(SCRIPTS / "train_cli.py")] + TINY + ["--total-steps", "10000000", "--run-dir", str(d),
                                                                    "--checkpoint.every", "100"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 900  # only a guard against a hung run: the test waits for the files
        while time.monotonic() < deadline and proc.poll() is None:
            ck = d / "checkpoints"
            if ck.is_dir() and len([p for p in ck.iterdir() if p.name.isdigit()]) >= 2:
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"no second checkpoint appeared (exit status {proc.poll()})")
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with Checkpointer(d / "checkpoints") as ck:
        latest = ck.latest_step()
    assert latest is not None and latest >= 200
    target = latest + 300
    assert run_cli("--resume", str(d), "--total-steps", str(target)) == 0
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == target
    steps = [r["step"] for r in rows]
    assert steps == sorted(set(steps)), "metrics stay monotone after a resume"
    assert steps[-3:] == [latest + 100, latest + 200, target]


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--env", "hopr"], "unknown env 'hopr'. Did you mean hopper?"),
        (["--agent.drop-per-critic", "5"], "drop_per_critic must be smaller than n_quantiles=5, got 5"),
        (["--loop.batch-size", "0"], "LoopConfig.batch_size must be a positive integer, got 0"),
        (["--buffer.capacity", "100000000000000"], "buffer.capacity="),
        (["--resume", "/nonexistent/run"], "no config.json and no checkpoint there"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(extra, message, capsys, tmp_path):
    args = list(extra)
    if "--resume" not in args:
        args += ["--run-dir", str(tmp_path / "r")]
    rc = run_cli(*args)
    err = capsys.readouterr().err.strip()
    assert rc == EXIT_BAD_INPUT
    assert message in err
    if "--resume" not in args:
        assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_unknown_algo_is_rejected(capsys, tmp_path):
    assert run_cli("--algo", "ppo", "--run-dir", str(tmp_path / "r")) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == "error: --algo 'ppo' is not one of tqc, sac, td3, ddpg"
    assert not (tmp_path / "r").exists()


# The CLI path is the same for every algo: sac in the smoke tier (test_baselines.py trains each algo in-process).
@pytest.mark.parametrize("algo", ["sac", pytest.param("td3", marks=pytest.mark.slow), pytest.param("ddpg", marks=pytest.mark.slow)])
def test_baselines_train_through_the_cli(algo, tmp_path):
    d = tmp_path / algo
    args = tiny.args("toy_point_goal", "--algo", algo, drop=tiny.TQC_FLAGS + ("--loop.grad-updates-per-step",))
    assert train_main(args + ["--total-steps", "200", "--run-dir", str(d)]) == 0
    stored = json.loads((d / "config.json").read_text())
    assert stored["train"]["algo"] == algo
    assert (d / "policy" / "actor.npz").is_file()
    assert train_main(["--resume", str(d), "--total-steps", "300", "--log.no-progress-bar"]) == 0
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert summary["env_steps"] == 300 and summary["algo"] == algo


def test_run_dir_with_a_different_run_is_not_touched(finished_run, capsys):
    before = _snapshot(finished_run)
    rc = run_cli("--total-steps", "200", "--run-dir", str(finished_run))
    assert rc == EXIT_BAD_INPUT
    assert "already holds a different run" in capsys.readouterr().err
    assert _snapshot(finished_run) == before


def test_corrupt_checkpoint_is_reported(tmp_path, capsys):
    d = tmp_path / "c"
    assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 0
    ck = d / "checkpoints"
    for f in ck.rglob("*"):
        if f.is_file() and f.stat().st_size > 1000:
            f.write_bytes(b"garbage")
    before = _snapshot(d)
    rc = run_cli("--resume", str(d), "--total-steps", "200")
    assert rc == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "checkpoint" in err.lower()
    assert _snapshot(d) == before


def test_max_minutes_stops_cleanly_with_a_final_evaluation(tmp_path):
    d = tmp_path / "m"
    assert run_cli("--total-steps", "10000000", "--max-minutes", "0.02", "--loop.eval-every", "0", "--run-dir", str(d)) == 0
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert summary["env_steps"] < 10_000_000
    assert "eval_success" in summary["final"]
    assert (d / "policy" / "actor.npz").is_file()
    assert (d / "checkpoints" / str(summary["env_steps"])).is_dir()


def test_exported_policy_loads_without_jax(finished_run):
    out = subprocess.run([sys.executable, str(SCRIPTS / "load_policy_without_jax.py"), str(finished_run / "policy")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(1,)"


def test_ctrl_c_stops_after_the_chunk_and_saves(tmp_path):
    d = tmp_path / "int"
    cmd = [sys.executable, str(SCRIPTS / "train_cli.py")] + TINY + ["--total-steps", "10000000", "--run-dir", str(d)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # SIGINT once the first chunk is logged (the handler is in place from the first chunk on), whatever the
    # time that takes; the deadlines only guard against a hung run.
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and proc.poll() is None and not (d / "metrics.jsonl").is_file():
        time.sleep(0.2)
    if not (d / "metrics.jsonl").is_file():
        proc.kill()
        pytest.fail(f"no chunk was logged (exit status {proc.wait()}): {proc.stderr.read()[-2000:]}")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    assert "stopping after this chunk" in err
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert (d / "checkpoints" / str(summary["env_steps"])).is_dir()
    assert (d / "policy" / "actor.npz").is_file()


def test_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, capsys):
    # toy_nan's reward is NaN at step 4 of every episode: the first update (after learning_starts = 200 env
    # steps, i.e. in the second chunk) makes the critic loss NaN. The checkpoint of the first chunk survives.
    from tqc_jax.run.checkpoint import Checkpointer
    from tqc_jax.cli.main import EXIT_NON_FINITE

    d = tmp_path / "nan"
    rc = train_main(tiny.args("toy_nan", "--loop.learning-starts", "200", "--loop.eval-every", "0",
                              "--checkpoint.every", "100", "--total-steps", "1000", "--run-dir", str(d),
                              drop=tiny.TQC_FLAGS + ("--loop.grad-updates-per-step", "--loop.num-eval-envs")))
    err = capsys.readouterr().err
    assert rc == EXIT_NON_FINITE
    assert "non-finite critic_loss = nan in the chunk ending at env step 200" in err
    assert "last good checkpoint is kept" in err
    ck = Checkpointer(d / "checkpoints")
    assert ck.latest_step() == 100
    assert not (d / "policy").exists()


def test_run_dir_that_is_a_file_is_one_line(capsys, tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    assert run_cli("--run-dir", str(f)) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err == f"error: --run-dir {f} is a file, not a directory; choose another --run-dir"
    assert f.read_text() == "mine"


def test_her_flags_on_an_env_without_goals_are_refused(capsys, tmp_path):
    tiny_counting = [a if a != "toy_point_goal" else "toy_counting" for a in TINY]
    d = tmp_path / "r"
    assert train_main(tiny_counting + ["--her.strategy", "final", "--run-dir", str(d)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --her.strategy final: toy_counting is not a goal-conditioned env")
    assert not d.exists()
    # Without --her.* flags the default HER settings are reported as off, not silently dropped.
    assert train_main(tiny_counting + ["--total-steps", "100", "--run-dir", str(d)]) == 0
    assert "HER: off (toy_counting has no goals)" in capsys.readouterr().out


def test_compile_cache_option(capsys, tmp_path):
    bad = tmp_path / "file"
    bad.write_text("x")
    assert run_cli("--compile-cache", str(bad / "sub"), "--run-dir", str(tmp_path / "r")) == EXIT_BAD_INPUT
    assert f"--compile-cache {bad / 'sub'}: cannot create it" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    from tqc_platform import resolve_compile_cache

    assert resolve_compile_cache("off", {}) is None and resolve_compile_cache("/x", {}) == "/x"
    assert resolve_compile_cache("auto", {"TQC_JAX_COMPILE_CACHE": "off"}) is None
    assert resolve_compile_cache("auto", {"XDG_CACHE_HOME": "/c"}) == "/c/tqc-jax/xla"


def test_compile_times_are_logged(finished_run):
    summary = json.loads((finished_run / "summary.json").read_text())["summary"]
    assert summary["compile_s"]["chunk"] > 0 and set(summary["compile_s"]) == {"chunk"}  # evaluation inside
    assert summary["first_chunk_s"] >= summary["compile_s"]["chunk"]


def test_importing_mjx_prints_no_warp_lines():
    out = subprocess.run([sys.executable, str(SCRIPTS / "import_mjx.py")], capture_output=True, text=True, timeout=900,
                         env=dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1])))
    assert out.returncode == 0, out.stderr[-2000:]
    assert "warp" not in (out.stdout + out.stderr).lower() and out.stdout.strip().endswith("ok")
