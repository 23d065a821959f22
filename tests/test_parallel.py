"""Data-parallel training (tqc_jax/training/parallel.py).

The pytest process has one CPU device; the multi-device checks run in subprocesses started with
XLA_FLAGS=... --xla_force_host_platform_device_count=2 (the flag must be set before JAX starts), with the
assertions inside and the exit status checked here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import toy_envs
from tqc_platform import configure_cpu_xla_flags
from tqc_jax.cli.main import EXIT_BAD_INPUT, maybe_initialize_distributed, parse_train_args, train_main
from tqc_jax.config import BufferConfig, LoopConfig, NormalizerConfig, TQCConfig, TrainConfig
from tqc_jax.training.parallel import DataParallelTrainer, check_divisible, parse_devices, resolve_devices
from tqc_jax.training.programs import Trainer, seed_list
from tqc_platform.errors import InputValueError

TESTS = Path(__file__).parent
SMALL_AGENT = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(16,), critic_hidden=(16,))


def goal_cfg(**loop) -> TrainConfig:
    base = dict(num_envs=4, total_steps=300, learning_starts=40, batch_size=32, grad_updates_per_step=2,
                steps_per_chunk=25, eval_every=0, num_eval_envs=4, seed=0)
    base.update(loop)
    return TrainConfig(env="point_goal", agent=SMALL_AGENT, buffer=BufferConfig(capacity=800),
                       normalizer=NormalizerConfig(enabled=True), loop=LoopConfig(**base))


def two_device_env() -> dict:
    env = dict(os.environ)
    if "XLA_FLAGS" not in env:
        configure_cpu_xla_flags(env)  # what importing tqc_jax would add (jax 0.10 CPU), kept next to ours
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), str(TESTS.parent), env.get("PYTHONPATH")) if p)
    return env


def run_two_devices(script: str, tmp_path: Path, timeout: int = 1200) -> str:  # a guard against a hang
    path = tmp_path / "two_devices.py"
    path.write_text(textwrap.dedent(script))
    out = subprocess.run([sys.executable, str(path), str(tmp_path)], env=two_device_env(), capture_output=True,
                         text=True, timeout=timeout, cwd=str(TESTS.parent))
    assert out.returncode == 0, f"stdout:\n{out.stdout[-4000:]}\nstderr:\n{out.stderr[-6000:]}"
    assert out.stdout.strip().endswith("OK"), out.stdout[-4000:]
    return out.stdout


# --------------------------------------------------------------------------------------- one device
def test_one_device_is_bit_identical_to_trainer():
    """n = 1 through the data-parallel code (shard_map, sharded carry layout, device keys, gathered
    metrics) gives exactly the single-device Trainer's carry and metrics, HER included."""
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
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b).reshape(np.shape(a)),
                                      err_msg=jax.tree_util.keystr(path))
    assert jax.device_get(ma) == jax.device_get(mb)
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
# The tiny TQC and the goal env's config both two-device scripts train (spliced into their text).
GOAL_CFG_SRC = """
SMALL = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(16,), critic_hidden=(16,))

def goal_cfg(**loop):
    base = dict(num_envs=4, total_steps=300, learning_starts=40, batch_size=32, grad_updates_per_step=2,
                steps_per_chunk=25, eval_every=0, num_eval_envs=4, seed=0)
    base.update(loop)
    return TrainConfig(env="point_goal", agent=SMALL, buffer=BufferConfig(capacity=800),
                       normalizer=NormalizerConfig(enabled=True), loop=LoopConfig(**base))
"""


TRAINER_SCRIPT = r"""
import dataclasses
import conftest  # noqa: F401 - registers the toy envs
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import PartitionSpec as P
import toy_envs
from tqc_jax.data import buffer as rb
from tqc_jax.agents.td3 import DDPG
from tqc_jax.config import (BufferConfig, DDPGConfig, LoopConfig, NormalizerConfig, TQCConfig, TrainConfig,
                            agent_config_for)
from tqc_jax.core.normalizer import RunningNorm
from tqc_jax.core.obs import flat_obs
from tqc_jax.training.parallel import AXIS, DataParallelTrainer, shard_map
from tqc_jax.agents.common import Batch
from tqc_jax.training.programs import Trainer

assert jax.device_count() == 2, jax.devices()
devs = jax.devices()
@GOAL_CFG@

def shards(x):
    return [np.asarray(s.data) for s in sorted(x.addressable_shards, key=lambda s: s.device.id)]

# 1. bad input: a clear error naming both numbers
for field, kw in (("num_envs", dict(num_envs=3)), ("batch_size", dict(batch_size=33))):
    try:
        DataParallelTrainer(goal_cfg(**kw), env=toy_envs.PointGoalEnv())
    except ValueError as e:
        msg = str(e)
        assert f"loop.{field}={kw[field]} is not divisible by the 2 devices" in msg, msg
    else:
        raise AssertionError(f"{field} not divisible by 2 was accepted")

# 2. the collectives: a pmean-ed update on two halves of a batch is the update on the whole batch
#    (DDPG: no noise in its update), and the normaliser merges the whole batch on both devices.
mesh = jax.sharding.Mesh(np.asarray(devs), (AXIS,))
dcfg = DDPGConfig(actor_hidden=(16,), critic_hidden=(16,))
plain, dist = DDPG(dcfg, 3, 2), DDPG(dcfg, 3, 2, axis_name=AXIS)
state = plain.init(jax.random.PRNGKey(0), RunningNorm.create(3))
ks = jax.random.split(jax.random.PRNGKey(1), 5)
batch = Batch(obs=jax.random.normal(ks[0], (64, 3)), action=jax.random.uniform(ks[1], (64, 2), minval=-1, maxval=1),
              reward=jax.random.normal(ks[2], (64,)), terminated=(jax.random.uniform(ks[3], (64,)) < 0.2) * 1.0,
              next_obs=jax.random.normal(ks[4], (64, 3)))
want, want_m = jax.jit(plain.update)(state, batch, jax.random.PRNGKey(2))
got, got_m = jax.jit(shard_map(dist.update, mesh, (P(), P(AXIS), P()), (P(), P())))(state, batch, jax.random.PRNGKey(2))
for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-5, atol=1e-6)
    s = shards(b)
    assert np.array_equal(s[0], s[1])
for k in want_m:
    np.testing.assert_allclose(float(got_m[k]), float(want_m[k]), rtol=2e-5, atol=1e-6)
norm0 = RunningNorm.create(3).update(jnp.ones((10, 3)))
want_n = norm0.update(batch.obs)
got_n = jax.jit(shard_map(lambda n, x: n.update(x, AXIS), mesh, (P(), P(AXIS)), P()))(norm0, batch.obs)
for f in ("count", "mean", "m2"):
    np.testing.assert_allclose(np.asarray(getattr(got_n, f)), np.asarray(getattr(want_n, f)), rtol=1e-5, atol=1e-6)
    s = shards(getattr(got_n, f))
    assert np.array_equal(s[0], s[1])

# 3. a short run on the goal env (HER): shardings, shapes, replicated params, per-device streams
cfg = goal_cfg(eval_every=150)
dp = DataParallelTrainer(cfg, env=toy_envs.PointGoalEnv())
assert dp.n_devices == 2 and dp.local_num_envs == 2 and dp.batch_size == 16
assert dp.loop.plan.rows == dp.loop.global_plan.rows == 200 and dp.loop.plan.num_envs == 2
carry = dp.init()

def check_layout(carry):
    for leaf in jax.tree_util.tree_leaves(carry.env.env):  # (num_envs, ...) split along the env axis
        assert leaf.shape[0] == 4 and leaf.sharding.spec == P(AXIS), (leaf.shape, leaf.sharding)
        assert [s.data.shape[0] for s in leaf.addressable_shards] == [2, 2]
    for leaf in jax.tree_util.tree_leaves(carry.buffer.data):  # (rows, num_envs, ...) split along axis 1
        assert leaf.shape[:2] == (200, 4) and leaf.sharding.spec == P(None, AXIS)
        assert [s.data.shape[:2] for s in leaf.addressable_shards] == [(200, 2), (200, 2)]
    assert carry.buffer.current_episode.sharding.spec == P(AXIS)
    for leaf in jax.tree_util.tree_leaves(carry.agent) + [carry.vec_step, carry.buffer.insert_count]:
        assert leaf.sharding.is_fully_replicated, leaf.sharding
        s = shards(leaf)
        assert len(s) == 2 and np.array_equal(s[0], s[1])  # bit-identical on both devices
    for k in (carry.key, carry.env.key):  # one key per device, different streams
        assert k.shape == (2, 2) and k.sharding.spec == P(AXIS)
        assert not np.array_equal(np.asarray(k)[0], np.asarray(k)[1])

check_layout(carry)
# device 0 starts from the single-device run's keys
single = Trainer(cfg, env=toy_envs.PointGoalEnv()).init()
np.testing.assert_array_equal(np.asarray(carry.key)[0], np.asarray(single.key))
for a, b in zip(jax.tree_util.tree_leaves(single.agent), jax.tree_util.tree_leaves(carry.agent)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

carry, history = dp.train(carry)
check_layout(carry)
assert dp.chunk_program._cache_size() == 1, "one compilation for all chunks (evaluations included)"
assert [h["env_steps"] for h in history] == [100, 200, 300]
last = history[-1]
assert "eval_success" in last and "eval_return" in last and np.isfinite(last["critic_loss"])
assert last["updates"] == 50 and last["train_episodes"] > 0
steps = int(carry.vec_step)
assert steps == 75 and int(carry.buffer.insert_count) == 75
# The normaliser saw every env's observations: count and mean over all 4 envs (buffer not wrapped yet).
norm = carry.agent.obs_norm
assert float(norm.count) == steps * 4
seen = np.asarray(flat_obs(jax.tree_util.tree_map(lambda x: np.asarray(x)[:steps], carry.buffer.data["obs"])))
seen = seen.reshape(steps * 4, -1)
np.testing.assert_allclose(np.asarray(norm.mean), seen.mean(0), rtol=1e-4, atol=1e-5)
np.testing.assert_allclose(np.asarray(norm.var), seen.var(0), rtol=1e-3, atol=1e-5)
# the two devices' envs ran different streams
g = shards(carry.buffer.data["obs"]["desired_goal"])
assert not np.array_equal(g[0], g[1])

# the baselines' pmean-ed updates keep their params identical on both devices too
for algo in ("sac", "td3"):
    bcfg = dataclasses.replace(goal_cfg(total_steps=200), algo=algo, agent=agent_config_for(algo, SMALL))
    bt = DataParallelTrainer(bcfg, env=toy_envs.PointGoalEnv())
    bc, bh = bt.train()
    assert bh[-1]["updates"] == 50 and np.isfinite(bh[-1]["critic_loss"]), (algo, bh[-1])
    for leaf in jax.tree_util.tree_leaves(bc.agent):
        s = shards(leaf)
        assert np.array_equal(s[0], s[1]), algo

print("OK")
"""
TRAINER_SCRIPT = TRAINER_SCRIPT.replace("@GOAL_CFG@\n", GOAL_CFG_SRC.lstrip("\n"))


@pytest.mark.slow
def test_two_devices_trainer(tmp_path):
    """Two fake CPU devices: bad input, exact collectives, carry shardings and shapes, params identical on both
    devices, normaliser statistics over every env."""
    run_two_devices(TRAINER_SCRIPT, tmp_path)


LEARNING_SCRIPT = r"""
import conftest  # noqa: F401 - registers the toy envs
import jax, jax.numpy as jnp, numpy as np
import toy_envs
from tqc_jax.config import LoopConfig, TQCConfig, TrainConfig
from tqc_jax.training.parallel import DataParallelTrainer

assert jax.device_count() == 2, jax.devices()
devs = jax.devices()

# The counting env that terminates at step 5 (gamma 0.9, reward 1): Q(t=0) = 4.0951 and Q(t=4) = 1.
# The 2-device run learns the same values as the 1-device run (same code, one device).
agent = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=0, actor_hidden=(32, 32), critic_hidden=(32, 32),
                  gamma=0.9, tau=0.05, critic_lr=1e-3, actor_lr=1e-3, alpha_lr=1e-9, init_alpha=1e-4)
ccfg = TrainConfig(env="counting", agent=agent, loop=LoopConfig(
    num_envs=4, total_steps=4 * 100 * 5, learning_starts=40, batch_size=64, grad_updates_per_step=4,
    steps_per_chunk=100, eval_every=0, num_eval_envs=2, seed=0))
q = {}
for n in (1, 2):
    t = DataParallelTrainer(ccfg, env=toy_envs.CountingEnv(episode_length=1000, terminate_at=5), devices=devs[:n])
    c, h = t.train()
    atoms = t.loop.agent.critic_atoms(c.agent, jnp.array([[0.0, 0.0], [0.8, 0.0]]), jnp.zeros((2, 1)))
    q[n] = np.asarray(atoms.mean(axis=(0, 2)))
    assert h[-1]["train_return"] == 5.0
print("Q", q)
for n in (1, 2):
    assert 3.6 < q[n][0] < 4.6 and 0.7 < q[n][1] < 1.3, q
assert np.all(np.abs(q[1] - q[2]) < 0.25), q
print("OK")
"""


@pytest.mark.slow  # a learning test: 2000 env steps of 4 updates each, on one and on two devices
def test_two_devices_learn_the_known_q_values(tmp_path):
    """The 2-device run learns the counting env's known Q values like the 1-device run."""
    run_two_devices(LEARNING_SCRIPT, tmp_path)


EVAL_SCRIPT = r"""
import conftest  # noqa: F401 - registers the toy envs
import jax
import toy_envs
from tqc_jax.config import BufferConfig, LoopConfig, NormalizerConfig, TQCConfig, TrainConfig
from tqc_jax.training.loop import eval_key
from tqc_jax.training.parallel import DataParallelTrainer
from tqc_jax.training.programs import select_seed

assert jax.device_count() == 2, jax.devices()
@GOAL_CFG@

# 3 episodes (one round, device 1's last row masked) and 6 (two rounds) on 2 rows per device, one seed and
# 2 seeds x devices: each run's metrics are those of the separate rollout (`Loop.evaluate`) of its agent with
# its key.
for n_eval, k in ((3, 1), (6, 1), (6, 2)):
    ecfg = goal_cfg(num_eval_envs=n_eval, eval_every=100, seed=1)
    et = DataParallelTrainer(ecfg, env=toy_envs.PointGoalEnv(episode_length=9, terminate_on_success=True),
                             num_seeds=k)
    assert et.loop.eval_rounds == (1 if n_eval == 3 else 2) and et.loop.num_envs == 2
    reference = jax.jit(et.loop.evaluate)
    agent_of = (lambda a, i: select_seed(a, i)) if k > 1 else (lambda a, i: a)
    want = {}

    def hook(c, step, ms):
        for i, s in enumerate(et.seeds):
            got = reference(agent_of(c.agent, i), eval_key(jax.random.PRNGKey(s), step))
            want[step, s] = {kk: float(v) for kk, v in got.items()}

    ec, eh = et.train(on_chunk=hook)
    hists = eh if k > 1 else [eh]
    for s, hist in zip(et.seeds, hists):
        evaluated = [h for h in hist if "eval_return" in h]
        assert [h["env_steps"] for h in evaluated] == [100, 200, 300]
        for h in evaluated:
            assert {kk: h[kk] for kk in want[h["env_steps"], s]} == want[h["env_steps"], s], (n_eval, k, s, h)
    ec, evs = et.evaluate(ec, 4321)
    for i, (s, ev) in enumerate(zip(et.seeds, evs)):
        got = reference(agent_of(ec.agent, i), eval_key(jax.random.PRNGKey(s), 4321))
        assert ev == {kk: float(v) for kk, v in got.items()}
# the data-parallel program traces the env's step once (see tests/test_train_loop.py)
ct = DataParallelTrainer(goal_cfg(), env=toy_envs.CountingEnv())
cc = ct.init()
mid = dict(toy_envs.TRACES)
assert set(ct.compile(cc).compile_times) == {"chunk"}
assert toy_envs.TRACES["step"] - mid["step"] == 1 and toy_envs.TRACES["reset"] - mid["reset"] == 1

print("OK")
"""
EVAL_SCRIPT = EVAL_SCRIPT.replace("@GOAL_CFG@\n", GOAL_CFG_SRC.lstrip("\n"))


@pytest.mark.slow
def test_two_devices_evaluation(tmp_path):
    """Two fake CPU devices, one seed and 2 seeds x devices: the evaluation inside the chunk's program (each
    device evaluating its rows' episodes, gathered) gives every run the metrics of its separate rollout, for
    3 episodes (a row masked) and 6 (two rounds); the program traces the env's step once."""
    run_two_devices(EVAL_SCRIPT, tmp_path)


CLI_SCRIPT = r"""
import contextlib, io, json, sys
from pathlib import Path
import conftest  # noqa: F401
import jax
import numpy as np
from tqc_jax.run.checkpoint import Checkpointer
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

assert jax.device_count() == 2
tmp = Path(sys.argv[1])
TINY = ["--env", "toy_point_goal", "--agent.n-quantiles", "5", "--agent.n-critics", "2",
        "--agent.drop-per-critic", "1", "--agent.actor-hidden", "16", "--agent.critic-hidden", "16",
        "--buffer.capacity", "4000", "--loop.num-envs", "4", "--loop.batch-size", "32",
        "--loop.grad-updates-per-step", "2", "--loop.steps-per-chunk", "25", "--loop.learning-starts", "40",
        "--loop.eval-every", "200", "--loop.num-eval-envs", "4", "--log.no-progress-bar"]

def rows(d):
    return [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]

def train_err(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = train_main(argv)
    return rc, err.getvalue().strip().splitlines()

# an uninterrupted 2-device run, and one checkpointed at 200 and resumed to 300
full, d = tmp / "full", tmp / "run"
assert train_main(TINY + ["--devices", "all", "--total-steps", "300", "--run-dir", str(full)]) == 0
assert train_main(TINY + ["--devices", "2", "--total-steps", "200", "--checkpoint.every", "100", "--run-dir", str(d)]) == 0
summary = json.loads((d / "summary.json").read_text())["summary"]
assert summary["devices"] == 2 and summary["env_steps"] == 200 and "eval_success" in summary["final"]
assert json.loads((d / "config.json").read_text())["devices"] == 2
assert (d / "policy" / "actor.npz").is_file()
assert Checkpointer(d / "checkpoints").all_steps() == [100, 200]
rc, lines = train_err(["--resume", str(d), "--total-steps", "300", "--log.no-progress-bar"])
assert rc == EXIT_BAD_INPUT and lines == [f"error: --resume {d}: the run was trained on 2 device(s), not 1; "
                                          "pass --devices 2"], lines
assert train_main(["--resume", str(d), "--devices", "2", "--total-steps", "300", "--log.no-progress-bar"]) == 0
got, ref = rows(d), rows(full)
assert [r["step"] for r in got] == [r["step"] for r in ref] == [100, 200, 300]
for k in ("critic_loss", "actor_loss", "alpha", "eval_return", "train_reward"):
    np.testing.assert_allclose([r.get(k, np.nan) for r in got], [r.get(k, np.nan) for r in ref], rtol=1e-5, err_msg=k)
pa, pb = np.load(d / "policy" / "actor.npz"), np.load(full / "policy" / "actor.npz")
for k in pa.files:
    np.testing.assert_allclose(pa[k], pb[k], rtol=1e-6, atol=1e-7)

# seeds x devices: 2 seeds vmapped inside each of the 2 devices; seed 0 is the 2-device run of seed 0 (to the
# rounding of batched matrix products), seed 1 differs.
sxd = tmp / "sxd"
assert train_main(TINY + ["--devices", "2", "--num-seeds", "2", "--total-steps", "200", "--run-dir", str(sxd)]) == 0
top = json.loads((sxd / "summary.json").read_text())
assert top["seeds"] == [0, 1] and top["env_steps"] == 200
s0, s1 = rows(sxd / "seed_0"), rows(sxd / "seed_1")
for k in ("critic_loss", "actor_loss", "alpha", "train_reward"):
    np.testing.assert_allclose([r[k] for r in s0], [r[k] for r in ref[:2]], rtol=1e-4, atol=1e-5, err_msg=k)
assert s0[-1]["critic_loss"] != s1[-1]["critic_loss"]

for extra, message in (
    (["--devices", "2", "--host-env", "FetchReach-v4"], "--host-env is not supported with --devices 2"),
    (["--devices", "2", "--loop.num-envs", "3"], "loop.num_envs=3 is not divisible by the 2 devices"),
    (["--devices", "3"], "--devices 3: only 2 cpu device(s) are visible"),
):
    bad = tmp / "bad"
    rc, lines = train_err(TINY + extra + ["--total-steps", "100", "--run-dir", str(bad)])
    assert rc == EXIT_BAD_INPUT and len(lines) == 1 and message in lines[0], (extra, rc, lines)
    assert not bad.exists()
print("OK")
"""


def test_two_devices_cli(tmp_path):
    """`--devices all|2` on two devices trains end to end and records the device count; a checkpointed run
    resumed (on 2 devices; another count is refused) continues as the uninterrupted one; the combinations it
    cannot do are refused with one line and exit status 2, before anything is written."""
    run_two_devices(CLI_SCRIPT, tmp_path)
