"""Data-parallel training (tqc_jax/training/parallel.py).

The pytest process has one CPU device; the multi-device checks are scripts (tests/scripts/two_devices_*.py)
run in subprocesses started with XLA_FLAGS=... --xla_force_host_platform_device_count=2 (the flag must be set
before JAX starts), with the assertions inside and the exit status checked here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import toy_envs
from close import RUN, assert_close, assert_metrics_close
from tiny import goal_cfg
from tqc_platform import configure_cpu_xla_flags
from tqc_jax.cli.main import EXIT_BAD_INPUT, maybe_initialize_distributed, parse_train_args, train_main
from tqc_jax.config import LoopConfig, TrainConfig
from tqc_jax.training.parallel import DataParallelTrainer, check_divisible, parse_devices, resolve_devices
from tqc_jax.training.programs import Trainer, seed_list
from tqc_platform.errors import InputValueError

TESTS = Path(__file__).parent
SCRIPTS = TESTS / "scripts"


def two_device_env() -> dict:
    env = dict(os.environ)
    if "XLA_FLAGS" not in env:
        configure_cpu_xla_flags(env)  # what importing tqc_jax would add (jax 0.10 CPU), kept next to ours
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), str(TESTS.parent), env.get("PYTHONPATH")) if p)
    return env


def run_two_devices(script: str, tmp_path: Path, timeout: int = 1200) -> str:  # a guard against a hang
    """Runs tests/scripts/`script` on two fake CPU devices with `tmp_path` as its argument; it prints OK."""
    out = subprocess.run([sys.executable, str(SCRIPTS / script), str(tmp_path)], env=two_device_env(),
                         capture_output=True, text=True, timeout=timeout, cwd=str(TESTS.parent))
    assert out.returncode == 0, f"stdout:\n{out.stdout[-4000:]}\nstderr:\n{out.stderr[-6000:]}"
    assert out.stdout.strip().endswith("OK"), out.stdout[-4000:]
    return out.stdout


# --------------------------------------------------------------------------------------- one device
def test_one_device_is_the_trainer():
    """n = 1 through the data-parallel code (shard_map, sharded carry layout, device keys, gathered
    metrics) gives the single-device Trainer's carry and metrics, HER included: the keys, counters and buffer
    indices exactly, the floats to `close.RUN` (two compiled programs of the same arithmetic; bit-identical on
    the CPUs seen so far, which XLA does not promise)."""
    env = toy_envs.PointGoalEnv()
    cfg = goal_cfg()
    single, dp = Trainer(cfg, env=env), DataParallelTrainer(cfg, env=env, devices=jax.devices()[:1])
    assert dp.n_devices == 1 and dp.local_num_envs == 4 and dp.batch_size == 32
    ca, cb = single.init(), dp.init()
    assert cb.key.shape == (1, 2) and cb.env.key.shape == (1, 2)  # per-device keys: a leading device axis
    for _ in range(3):
        ca, ma = single.chunk(ca)
        cb, mb = dp.chunk(cb)
    flat_a = jax.tree_util.tree_flatten_with_path(ca)[0]
    flat_b = jax.tree_util.tree_leaves(cb)
    assert len(flat_a) == len(flat_b)
    for (path, a), b in zip(flat_a, flat_b):
        assert_close(np.asarray(a), np.asarray(b).reshape(np.shape(a)), **RUN, what=jax.tree_util.keystr(path))
    assert_metrics_close(jax.device_get(ma), jax.device_get(mb), **RUN)
    assert int(cb.buffer.insert_count) == 75 and float(ma["updates"]) > 0


def test_devices_values_and_errors():
    """Bad --devices values are the user's input errors (`InputValueError`: one line, exit status 2)."""
    assert parse_devices("all") == "all" and parse_devices("2") == 2 and parse_devices(3) == 3
    for bad in ("0", "-1", "two", "1.5"):
        with pytest.raises(InputValueError, match="--devices must be a positive integer or 'all'"):
            parse_devices(bad)
    assert resolve_devices("all") == jax.devices() and resolve_devices(1) == jax.devices()[:1]
    with pytest.raises(InputValueError, match=r"--devices 5: only 1 cpu device\(s\) are visible"):
        resolve_devices(5)
    with pytest.raises(InputValueError, match="loop.num_envs=3 is not divisible by the 2 devices"):
        check_divisible(TrainConfig(env="toy_point_goal", loop=LoopConfig(num_envs=3, batch_size=4)), 2)
    with pytest.raises(InputValueError, match="num_seeds must be a positive integer, got 0"):
        seed_list(0, 0)


def test_cli_devices_on_one_device(tmp_path, capsys):
    base = ["--env", "toy_point_goal", "--run-dir", str(tmp_path / "r")]
    assert parse_train_args(base).devices == "1"  # the default: the single-device path
    assert train_main(base + ["--devices", "2"]) == EXIT_BAD_INPUT  # checked where the program is built
    assert capsys.readouterr().err.strip() == "error: --devices 2: only 1 cpu device(s) are visible"
    assert train_main(base + ["--devices", "two"]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == "error: --devices must be a positive integer or 'all', got 'two'"
    assert not (tmp_path / "r").exists()


def test_distributed_flags_call_jax_distributed_initialize(monkeypatch, capsys, tmp_path):
    """Only the argument handling can be tested on one machine: what reaches jax.distributed.initialize."""
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    assert maybe_initialize_distributed(["--env", "x"]) is False and calls == []
    # all from the cluster env; JAX's own time-out a minute after the watchdog's (tqc_jax.training.processes.initialize)
    assert maybe_initialize_distributed(["--distributed"]) is True and calls == [{"initialization_timeout": 360}]
    assert maybe_initialize_distributed(["--distributed", "--coordinator-address", "10.0.0.1:1234",
                                         "--num-processes", "2", "--process-id", "1", "--distributed-timeout", "5"])
    assert calls[-1] == {"coordinator_address": "10.0.0.1:1234", "num_processes": 2, "process_id": 1,
                         "initialization_timeout": 65}
    n = len(calls)
    for argv, message in (
        (["--num-processes", "2"], "error: --num-processes needs --distributed"),
        (["--distributed-timeout", "5"], "error: --distributed-timeout needs --distributed"),
        (["--distributed", "--num-processes", "2", "--process-id", "2"], "error: --process-id must be in [0, 2), got 2"),
        (["--distributed", "--process-id", "-1"], "error: --process-id must be non-negative, got -1"),
        (["--distributed", "--num-processes", "zero"], "error: --num-processes must be an integer, got 'zero'"),
        (["--distributed", "--distributed-timeout", "0"],
         "error: --distributed-timeout must be a positive number of seconds, got 0"),
        (["--distributed", "--coordinator-address", "host0"], "error: --coordinator-address must be HOST:PORT, got 'host0'"),
    ):
        assert train_main(argv + ["--run-dir", str(tmp_path / "r")]) == EXIT_BAD_INPUT
        assert capsys.readouterr().err.strip() == message
    assert len(calls) == n

    def fail(**kw):
        raise RuntimeError("no cluster")

    monkeypatch.setattr(jax.distributed, "initialize", fail)
    assert train_main(["--distributed", "--run-dir", str(tmp_path / "r")]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == (
        "error: --distributed: jax.distributed.initialize failed: RuntimeError: no cluster")
    assert not (tmp_path / "r").exists()


# -------------------------------------------------------------------------------------- two devices
@pytest.mark.slow
def test_two_devices_trainer(tmp_path):
    """Two fake CPU devices: bad input, exact collectives, carry shardings and shapes, params identical on both
    devices, normaliser statistics over every env."""
    run_two_devices("two_devices_trainer.py", tmp_path)


@pytest.mark.slow  # a learning test: 2000 env steps of 4 updates each, on one and on two devices
def test_two_devices_learn_the_known_q_values(tmp_path):
    """The 2-device run learns the counting env's known Q values like the 1-device run."""
    run_two_devices("two_devices_learning.py", tmp_path)


@pytest.mark.slow
def test_two_devices_evaluation(tmp_path):
    """Two fake CPU devices, one seed and 2 seeds x devices: the evaluation inside the chunk's program (each
    device evaluating its rows' episodes, gathered) gives every run the metrics of its separate rollout, for
    3 episodes (a row masked) and 6 (two rounds); the program traces the env's step once."""
    run_two_devices("two_devices_evaluation.py", tmp_path)


@pytest.mark.slow  # ~45 s of subprocess compiles; the smoke tier keeps test_one_device_is_the_trainer
def test_two_devices_cli(tmp_path):
    """`--devices all|2` on two devices trains end to end and records the device count; a checkpointed run
    resumed (on 2 devices; another count is refused) continues as the uninterrupted one; the combinations it
    cannot do are refused with one line and exit status 2, before anything is written."""
    run_two_devices("two_devices_cli.py", tmp_path)
