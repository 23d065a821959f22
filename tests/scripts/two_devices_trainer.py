"""Two fake CPU devices: the data-parallel trainer (tests/test_parallel.py::test_two_devices_trainer).

Run in a process started with XLA_FLAGS=--xla_force_host_platform_device_count=2; prints OK when every
check passed: bad input, exact collectives, carry shardings and shapes, params identical on both devices,
normaliser statistics over every env.
"""

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

import toy_envs
from close import assert_trees_close
from tiny import TQC, goal_cfg
from tqc_jax.agents.common import Batch
from tqc_jax.agents.td3 import DDPG
from tqc_jax.config import DDPGConfig, agent_config_for
from tqc_jax.core.normalizer import RunningNorm
from tqc_jax.core.obs import flat_obs
from tqc_jax.training.parallel import AXIS, DataParallelTrainer, shard_map
from tqc_jax.training.programs import Trainer

assert jax.device_count() == 2, jax.devices()
devs = jax.devices()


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
        # bit-identical on both devices: one program on each, the all-reduce hands both the same sum, so exact
        assert len(s) == 2 and np.array_equal(s[0], s[1])
    for k in (carry.key, carry.env.key):  # one key per device, different streams
        assert k.shape == (2, 2) and k.sharding.spec == P(AXIS)
        assert not np.array_equal(np.asarray(k)[0], np.asarray(k)[1])


check_layout(carry)
# device 0 starts from the single-device run's keys (integers: exact) and agent (the same initialisers in two
# programs: to a rounding)
single = Trainer(cfg, env=toy_envs.PointGoalEnv()).init()
np.testing.assert_array_equal(np.asarray(carry.key)[0], np.asarray(single.key))
assert_trees_close(single.agent, carry.agent, rtol=1e-6, atol=1e-7)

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
    bcfg = goal_cfg(agent=agent_config_for(algo, TQC), algo=algo, total_steps=200)
    bt = DataParallelTrainer(bcfg, env=toy_envs.PointGoalEnv())
    bc, bh = bt.train()
    assert bh[-1]["updates"] == 50 and np.isfinite(bh[-1]["critic_loss"]), (algo, bh[-1])
    for leaf in jax.tree_util.tree_leaves(bc.agent):
        s = shards(leaf)
        assert np.array_equal(s[0], s[1]), algo

print("OK")
