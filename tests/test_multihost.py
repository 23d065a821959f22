"""Multi-process training for real: two `jax.distributed` processes on 127.0.0.1 with CPU collectives (gloo).

Each run starts `scripts/train.py` (through `tests/run_with_toys.py`, so the toy envs exist) in subprocesses:
N processes through `scripts/launch_local.py`, or one process with as many fake CPU devices
(`--xla_force_host_platform_device_count`). The same mesh of devices then runs the same programs, so the two
give the same numbers bit for bit: the collectives reduce over two devices (a + b is the same either way
round) or gather exactly. Every subprocess runs in its own process group, killed if the test fails or its
hang guard (`HANG_S`, far above the runs' ~1-2 minutes; not a pass/fail decision by speed) runs out.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import zlib
from pathlib import Path

import numpy as np
import pytest

import tiny
from tqc_jax.run.checkpoint import checksum_ok, list_steps
from tqc_jax.config import TD3Config, TrainConfig
from tqc_jax.training.loop import Loop
from tqc_jax.training.parallel import allreduce_volume

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SCRIPTS = TESTS / "scripts"
HANG_S = 900
TOYS = [sys.executable, str(TESTS / "run_with_toys.py")]
TRAIN = str(ROOT / "scripts" / "train.py")
LAUNCH = [sys.executable, str(ROOT / "scripts" / "launch_local.py")]
TIMING = {"time", "run_time", "wall_time", "sps"}  # the only metrics that may differ between two runs

TINY = tiny.args(None, "--compile-cache", "off", "--devices", "all")
# The goal env: HER relabelling inside each device's buffer slice, the normaliser merged over the processes.
GOAL = ["--env", "toy_point_goal", "--normalizer.enabled", "--loop.eval-every", "200", "--total-steps", "300",
        "--checkpoint.every", "100"] + TINY


def env_vars(cpu_devices=None) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    env.pop("XLA_FLAGS", None)  # launch_local.py / the single run below set the device count themselves
    if cpu_devices is not None:
        from tqc_platform import configure_cpu_xla_flags

        env["JAX_PLATFORMS"] = "cpu"
        configure_cpu_xla_flags(env)
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={cpu_devices}".strip()
    return env


def run(cmd, env, timeout=HANG_S):
    """(returncode, stdout, stderr) of `cmd` in its own process group, which is killed on a timeout."""
    proc = subprocess.Popen(cmd, env=env, cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return proc.returncode, out, err


def launch(args, n=2, cpu_devices=1, script=TRAIN):
    """`scripts/launch_local.py -n N --cpu-devices K -- python tests/run_with_toys.py SCRIPT ARGS`."""
    return run(LAUNCH + ["-n", str(n), "--cpu-devices", str(cpu_devices), "--"] + TOYS + [script] + list(args),
               env_vars())


def single(args, cpu_devices):
    return run(TOYS + [TRAIN] + list(args), env_vars(cpu_devices))


def ok(result) -> str:
    rc, out, err = result
    assert rc == 0, f"exit status {rc}\nstdout:\n{out[-4000:]}\nstderr:\n{err[-6000:]}"
    return out


def rows(run_dir: Path):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def stored_state(run_dir: Path):
    """{leaf path: array} of the run's newest checkpoint, read as host arrays whatever wrote it."""
    import logging

    import jax
    import orbax.checkpoint as ocp

    logging.getLogger("absl").setLevel(logging.ERROR)
    path = run_dir / "checkpoints" / str(list_steps(run_dir / "checkpoints")[-1]) / "state"
    ckptr = ocp.PyTreeCheckpointer()
    meta = ckptr.metadata(path)
    tree = getattr(getattr(meta, "item_metadata", meta), "tree", getattr(meta, "item_metadata", meta))
    args = jax.tree_util.tree_map(lambda m: ocp.RestoreArgs(restore_type=np.ndarray), tree)
    state = ckptr.restore(path, args=ocp.args.PyTreeRestore(restore_args=args))
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_leaves_with_path(state)}


def files(run_dir: Path):
    """The run dir's files, relative (TensorBoard event names hold the host and time: only their folder)."""
    return sorted(str(p.relative_to(run_dir).parent if "tb" in p.parts else p.relative_to(run_dir))
                  for p in run_dir.rglob("*") if p.is_file() and "checkpoints" not in p.parts)


def assert_same_run(a: Path, b: Path, rtol: float = 0.0, atol: float = 0.0) -> None:
    """Two run dirs hold the same training: every logged metric (but timings), the exported policy and the
    whole final checkpointed carry (agent, optimiser states, env states, buffer, keys). Bit for bit unless
    `rtol`/`atol` are given; integer leaves (keys, counters, episode ids) always exactly."""
    def same(x, y, what):
        x, y = np.asarray(x), np.asarray(y)
        if (rtol or atol) and np.issubdtype(y.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=what)
        else:
            np.testing.assert_array_equal(x, y, err_msg=what)

    ra, rb = rows(a), rows(b)
    assert [r["step"] for r in ra] == [r["step"] for r in rb]
    for x, y in zip(ra, rb):
        assert sorted(x) == sorted(y)
        for k in set(x) - TIMING:
            same(np.nan if x[k] is None else x[k], np.nan if y[k] is None else y[k], f"step {x['step']} {k}")
    pa, pb = np.load(a / "policy" / "actor.npz"), np.load(b / "policy" / "actor.npz")
    assert pa.files == pb.files
    for k in pa.files:
        same(pa[k], pb[k], k)
    sa, sb = stored_state(a), stored_state(b)
    assert sorted(sa) == sorted(sb) and len(sa) > 50
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and sa[k].shape == sb[k].shape, k
        same(sa[k], sb[k], k)


@pytest.fixture(scope="module")
def goal_runs(tmp_path_factory):
    """The goal-env run as 2 processes x 1 CPU device and as 1 process x 2 fake CPU devices."""
    tmp = tmp_path_factory.mktemp("goal")
    multi, one = tmp / "two_processes", tmp / "one_process"
    out = ok(launch(GOAL + ["--run-dir", str(multi)]))
    ok(single(GOAL + ["--run-dir", str(one)], cpu_devices=2))
    return multi, one, out


# ------------------------------------------------------------------------------------------- runs
@pytest.mark.slow
def test_two_processes_equal_one_process_goal_env(goal_runs):
    """HER on the sharded buffer, the normaliser over both processes, evaluations and checkpoints: the
    2-process run is the 1-process 2-device run bit for bit. Only process 0 prints and writes the run's
    files; process 1 writes nothing but its checkpoint shards."""
    multi, one, out = goal_runs
    assert_same_run(multi, one)
    assert files(multi) == files(one)
    assert not [p for p in multi.parent.iterdir() if p.name not in ("two_processes", "one_process")]
    lines = out.splitlines()
    assert lines and all(line.startswith("[0] ") or "[Gloo]" in line for line in lines), lines
    assert any("all-reduce per update: 0.002 MB (gradients of actor 98 + critics 330 + alpha 1 float32 values, "
               "7 metrics); per vector step: 2 updates + normaliser 7 values = 0.004 MB over 2 processes" in line
               for line in lines), lines
    assert list_steps(multi / "checkpoints") == [100, 200, 300]
    for d in (multi / "checkpoints" / "100" / "state").iterdir():  # each process wrote its own shards
        assert d.name in ("_METADATA", "_sharding", "array_metadatas", "commit_success.txt", "d", "manifest.ocdbt",
                          "ocdbt.process_0", "ocdbt.process_1"), d
    assert (multi / "checkpoints" / "100" / "state" / "ocdbt.process_1").is_dir()
    summary = json.loads((multi / "summary.json").read_text())["summary"]
    assert summary["devices"] == 2 and summary["env_steps"] == 300 and "eval_success" in summary["final"]


@pytest.mark.slow
def test_two_processes_of_two_devices_equal_one_process_of_four(tmp_path):
    """A small env without goals, 2 processes x 2 CPU devices against 1 process x 4: every metric, the policy
    and the whole carry to float32 rounding (rtol 1e-5, atol 1e-6), every integer leaf exactly. Not bit for
    bit: a pmean over 4 devices sums 4 values, gloo's ring between the processes in another order than XLA's
    all-reduce within one process, so a gradient can differ in its last bit, which the ~180 Adam updates of
    the run carry on (measured: at most 1.2e-7 absolute, 1.6e-6 relative, in 30 of the 60 leaves)."""
    args = ["--env", "toy_counting", "--total-steps", "400", "--loop.eval-every", "400"] + TINY
    multi, one = tmp_path / "two_processes", tmp_path / "one_process"
    ok(launch(args + ["--run-dir", str(multi)], cpu_devices=2))
    ok(single(args + ["--run-dir", str(one)], cpu_devices=4))
    assert_same_run(multi, one, rtol=1e-5, atol=1e-6)
    assert json.loads((multi / "summary.json").read_text())["summary"]["devices"] == 4


@pytest.mark.slow
def test_a_checkpoint_resumes_in_the_other_layout(goal_runs, tmp_path):
    """The 2-process run's checkpoint resumed by 1 process with 2 devices (its per-shard checksums checked on
    whole arrays), and the 1-process run's resumed by 2 processes (its whole-leaf checksums checked by
    gathering): both continue to the same run, bit for bit."""
    import shutil

    multi, one, _ = goal_runs
    a, b = tmp_path / "from_two_processes", tmp_path / "from_one_process"
    shutil.copytree(multi, a)
    shutil.copytree(one, b)
    more = ["--devices", "all", "--total-steps", "400", "--log.no-progress-bar", "--compile-cache", "off"]
    ok(single(["--resume", str(a)] + more, cpu_devices=2))
    ok(launch(["--resume", str(b)] + more))
    assert_same_run(a, b)
    assert [r["step"] for r in rows(a)] == [100, 200, 300, 400]


@pytest.mark.slow
def test_an_mjx_env_in_two_processes(tmp_path):
    """The issue's command, shortened: MJX's model would sit on process 0's device and its zero-size per-env
    arrays would come back replicated after a chunk; two chunks with a checkpoint between them run."""
    run_dir = tmp_path / "run"
    out = ok(run(LAUNCH + ["-n", "2", "--cpu-devices", "1", "--", sys.executable, TRAIN, "--env", "inverted_pendulum",
                           "--num-envs", "4", "--total-steps", "80", "--loop.steps-per-chunk", "10",
                           "--loop.learning-starts", "20", "--loop.batch-size", "16", "--loop.grad-updates-per-step", "1",
                           "--loop.num-eval-envs", "2", "--agent.actor-hidden", "16", "--agent.critic-hidden", "16",
                           "--checkpoint.every", "40", "--devices", "all", "--run-dir", str(run_dir),
                           "--log.no-progress-bar", "--compile-cache", "off"], env_vars()))
    assert "[0] done: 80 env steps" in out
    assert list_steps(run_dir / "checkpoints") == [40, 80] and [r["step"] for r in rows(run_dir)] == [40, 80]


@pytest.mark.slow
def test_killed_after_a_checkpoint_and_resumed_equals_the_uninterrupted_run(goal_runs, tmp_path):
    """A 2-process run killed (SIGKILL, both processes) once its first checkpoint is written, resumed by 2
    processes, ends exactly where the uninterrupted 2-process run ends."""
    multi, _, _ = goal_runs
    script = SCRIPTS / "block_after_checkpoint.py"
    run_dir = tmp_path / "run"
    cmd = LAUNCH + ["-n", "2", "--cpu-devices", "1", "--"] + TOYS + [str(script)] + GOAL + ["--run-dir", str(run_dir)]
    proc = subprocess.Popen(cmd, env=env_vars(), cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    written, seen, err = threading.Event(), [], []
    threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True).start()

    def watch():
        for line in proc.stdout:
            seen.append(line)
            if sum("checkpoint 100 written" in s for s in seen) == 2:
                written.set()
        written.set()  # the launcher ended: the assertion below says how

    threading.Thread(target=watch, daemon=True).start()
    try:
        assert written.wait(HANG_S), "hang guard: no checkpoint within the time limit"
        assert proc.poll() is None, f"the run ended by itself ({proc.returncode}):\n{''.join(seen)}\n{''.join(err)}"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both training processes
        proc.wait()
    assert list_steps(run_dir / "checkpoints") == [100]
    assert not (run_dir / "summary.json").exists() and not (run_dir / "policy").exists()
    out = ok(launch(["--resume", str(run_dir), "--devices", "all", "--total-steps", "300", "--checkpoint.every", "100",
                     "--log.no-progress-bar", "--compile-cache", "off"]))
    assert "[0] resumed" in out and "at env step 100" in out
    assert_same_run(run_dir, multi)
    assert list_steps(run_dir / "checkpoints") == [100, 200, 300]


@pytest.mark.slow
def test_a_sigterm_to_one_process_stops_both_with_a_checkpoint(tmp_path):
    """SIGTERM to process 1 after its first checkpoint (at env step 100, inside that chunk's bookkeeping): both
    processes stop after that same chunk, with the final evaluation, checkpoint, summary and policy, and exit 0.
    The chunk is determined: the flag the handler sets is reduced over the processes at the end of each chunk."""
    script = SCRIPTS / "sigterm_after_checkpoint.py"
    run_dir = tmp_path / "run"
    args = GOAL + ["--run-dir", str(run_dir), "--total-steps", "20000", "--checkpoint.every", "100",
                   "--checkpoint.keep", "1"]
    out = ok(launch(args, script=str(script)))
    summary = json.loads((run_dir / "summary.json").read_text())["summary"]
    stopped = summary["env_steps"]
    assert stopped == 100 and list_steps(run_dir / "checkpoints") == [100]
    assert f"[0] stopping at env step {stopped:,}: a process got SIGTERM (a preemption?)" in out.splitlines()
    assert rows(run_dir)[-1]["step"] == stopped and "eval_success" in rows(run_dir)[-1]
    assert (run_dir / "policy" / "actor.npz").is_file()


# -------------------------------------------------------------------------------------- bad input
def one_line_error(result, status=2) -> str:
    rc, out, err = result
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == status and len(lines) == 1, f"exit status {rc}\nstdout:\n{out[-3000:]}\nstderr:\n{err[-4000:]}"
    return lines[0]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # two JAX processes one after the other, each waiting its 3 s: the smoke tier keeps one 2-process test
def test_a_coordinator_that_never_answers_ends_with_one_line(tmp_path):
    """Nothing listens at the coordinator's address: process 1 gives up after --distributed-timeout (3 s), with
    one line and exit status 2, and writes nothing. (HANG_S only guards against a hang.)"""
    port = free_port()
    result = run([sys.executable, TRAIN, "--env", "inverted_pendulum", "--distributed", "--coordinator-address",
                  f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1", "--distributed-timeout", "3",
                  "--run-dir", str(tmp_path / "r")], env_vars(cpu_devices=1))
    assert one_line_error(result) == (
        f"error: --distributed: the coordinator 127.0.0.1:{port} did not answer within 3 s (--distributed-timeout); "
        "start process 0 there, or pass its HOST:PORT as --coordinator-address")
    # the coordinator itself, when the other process never comes
    result = run([sys.executable, TRAIN, "--env", "inverted_pendulum", "--distributed", "--coordinator-address",
                  f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "0", "--distributed-timeout", "3",
                  "--run-dir", str(tmp_path / "r")], env_vars(cpu_devices=1))
    assert one_line_error(result) == (
        f"error: --distributed: not all 2 processes joined the coordinator at 127.0.0.1:{port} within 3 s "
        "(--distributed-timeout); start every process with the same --coordinator-address and --num-processes and "
        "its own --process-id")
    assert not (tmp_path / "r").exists()


# the smoke tier's one 2-process test (both processes stop before anything compiles)
def test_processes_with_different_settings_or_devices_stop_with_one_line(tmp_path):
    """Started by hand (a plain launcher), process 1 with another --seed: both processes stop at the start with
    the same line naming the difference; `--devices 1` in a multi-process run is refused on both."""
    port = free_port()
    base = [TRAIN, "--env", "toy_point_goal", "--total-steps", "100", "--run-dir", str(tmp_path / "r"), "--distributed",
            "--coordinator-address", f"127.0.0.1:{port}", "--num-processes", "2", "--distributed-timeout", "120"]
    procs = [subprocess.Popen(TOYS + base + ["--process-id", str(i), "--seed", str(i)], env=env_vars(cpu_devices=1),
                              cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) for i in range(2)]
    try:
        results = [(p.returncode,) + outs for p in procs for outs in [p.communicate(timeout=HANG_S)]]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    for result in results:
        assert one_line_error(result) == (
            "error: --distributed: process 1's run settings differ from process 0's (train.loop.seed: 1 vs 0); "
            "every process must run the same command")
    assert not (tmp_path / "r").exists()

    result = launch(["--env", "toy_point_goal", "--total-steps", "100", "--run-dir", str(tmp_path / "r"),
                     "--devices", "1"])
    rc, out, err = result
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and lines, (rc, out, err)
    assert set(lines) <= {f"[{i}] error: --devices 1 with --distributed: a multi-process run trains on every "
                          f"process's devices; pass --devices all (2 devices over 2 processes)" for i in range(2)}, lines
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------- launcher
def test_launch_local_prefixes_output_and_stops_all_on_the_first_failure(tmp_path):
    """Process 1 fails (status 7) while process 0 would run forever: the launcher stops process 0 and exits 7;
    every process got the --distributed flags of its index; output lines carry the process prefix."""
    script = SCRIPTS / "launched.py"
    rc, out, err = run(LAUNCH + ["-n", "2", "--grace-s", "1", "--", sys.executable, str(script), "--x"], env_vars())
    assert rc == 7, (rc, out, err)
    lines = sorted(out.splitlines())
    assert len(lines) == 2
    for i, line in enumerate(lines):
        assert line.startswith(f"[{i}] --x --distributed --coordinator-address 127.0.0.1:"), line
        assert line.endswith(f" --num-processes 2 --process-id {i}"), line
    assert sorted(err.splitlines()) == ["[0] to stderr 0", "[1] to stderr 1"]
    rc, out, err = run(LAUNCH + ["-n", "2", "--", sys.executable, "-c", "print('hi')"], env_vars())
    assert rc == 0 and sorted(out.splitlines()) == ["[0] hi", "[1] hi"], (rc, out, err)
    rc, out, err = run(LAUNCH + ["-n", "0", "--", "true"], env_vars())
    assert rc == 2 and err.strip() == "error: -n must be a positive integer, got 0"


# ----------------------------------------------------------------------------------- unit checks
def test_allreduce_volume_counted_from_param_shapes():
    """The tiny agent on the goal env (obs 3 = 2 + goal 1, action 1), counted by hand:
    actor 3 -> 16 -> 2 (mean, log-std): 3 * 16 + 16 + 16 * 2 + 2 = 98; each critic (3 + 1) -> 16 -> 5 atoms:
    4 * 16 + 16 + 16 * 5 + 5 = 165, two of them 330; alpha 1; 7 update metrics: 436 values, 1,744 bytes per
    update. Per vector step: G = 2 updates and the normaliser's count, sum and M2 (1 + 3 + 3 = 7 values):
    (2 * 436 + 7) * 4 = 3,516 bytes."""
    import toy_envs

    cfg = tiny.goal_cfg(total_steps=100)
    v = allreduce_volume(Loop(cfg, env=toy_envs.PointGoalEnv()))
    assert (v.actor, v.critics, v.alpha, v.metrics, v.normaliser) == (98, 330, 1, 7, 7)
    assert v.bytes_per_update == 1744 and v.bytes_per_vector_step == 3516
    td3 = TrainConfig(env="point_goal", algo="td3", agent=TD3Config(actor_hidden=(16,), critic_hidden=(16,)),
                      loop=cfg.loop)
    v = allreduce_volume(Loop(td3, env=toy_envs.PointGoalEnv()))
    # TD3: the same actor network (its log-std half unused: a zero gradient, reduced all the same) 98; two scalar
    # critics 4 -> 16 -> 1: 2 * (64 + 16 + 16 + 1) = 194; no temperature; normaliser off (the default)
    assert (v.actor, v.critics, v.alpha, v.metrics, v.normaliser) == (98, 194, 0, 4, 0)


def test_checksums_of_a_checkpoint_in_another_layout():
    """A leaf saved shard by shard (several processes) is checked on a whole array (restored by one process)
    by slicing it; a damaged shard is found; a whole-leaf CRC checks a whole array."""
    def crc(a):
        return zlib.crc32(np.ascontiguousarray(a).reshape(-1).view(np.uint8)) & 0xFFFFFFFF

    x = np.arange(24, dtype=np.float32).reshape(3, 8)
    shards = [{"start": [0, s], "shape": [3, 4], "crc32": crc(x[:, s:s + 4])} for s in (0, 4)]
    assert checksum_ok(x, {"shards": shards})
    bad = x.copy()
    bad[2, 5] += 1
    assert not checksum_ok(bad, {"shards": shards})
    assert checksum_ok(x, {"crc32": crc(x)}) and not checksum_ok(bad, {"crc32": crc(x)})


def test_cpu_collectives_are_gloo_unless_the_user_chose():
    import jax

    from tqc_platform import configure_cpu_collectives

    previous = jax.config.jax_cpu_collectives_implementation
    try:
        jax.config.update("jax_cpu_collectives_implementation", None)  # no cross-process CPU collectives
        assert configure_cpu_collectives({"JAX_CPU_COLLECTIVES_IMPLEMENTATION": "mpi"}) is None  # the user decides
        assert configure_cpu_collectives({}) == "gloo" == jax.config.jax_cpu_collectives_implementation
    finally:
        jax.config.update("jax_cpu_collectives_implementation", previous)
