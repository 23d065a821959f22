"""Two fake CPU devices: TQC's adaptive d under data parallelism (tests/test_adaptive_drop.py::test_two_devices).

Run in a process started with XLA_FLAGS=--xla_force_host_platform_device_count=2; prints OK when every check
passed: the return tracker is sharded along the env axis, the adaptive d and its bookkeeping are identical on
both devices, and the pairs each update of d averaged are those of all envs (summed over the devices), as many
as a one-device run counts (the counting env's episodes end at the same steps whatever the actions).
"""

import dataclasses

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
import jax
import numpy as np
from jax.sharding import PartitionSpec as P

import tiny
from tqc_jax.config import TrainConfig
from tqc_jax.training.parallel import AXIS, DataParallelTrainer
from tqc_jax.training.programs import Trainer

assert jax.device_count() == 2, jax.devices()

agent = dataclasses.replace(tiny.TQC, adaptive_drop=True, gamma=0.5, drop_max=3.0, drop_every=8, drop_horizon=3,
                            drop_pairs=2)
cfg = TrainConfig(env="toy_counting", agent=agent, loop=tiny.loop_cfg(total_steps=200))
dp = DataParallelTrainer(cfg)
carry, history = dp.train()
for leaf in jax.tree_util.tree_leaves(carry.returns):
    assert leaf.shape[0] == 4 and leaf.sharding.spec == P(AXIS), (leaf.shape, leaf.sharding)
    assert [s.data.shape[0] for s in leaf.addressable_shards] == [2, 2]
for leaf in jax.tree_util.tree_leaves(carry.agent.calibration):
    s = [np.asarray(x.data) for x in sorted(leaf.addressable_shards, key=lambda x: x.device.id)]
    assert leaf.sharding.is_fully_replicated and np.array_equal(s[0], s[1]), leaf.sharding
one, _ = Trainer(cfg).train()
c2, c1 = jax.device_get(carry.agent.calibration), jax.device_get(one.agent.calibration)
for name in ("updates", "pairs", "gap_count", "last_update"):
    assert np.array_equal(getattr(c2, name), getattr(c1, name)), (name, getattr(c2, name), getattr(c1, name))
assert int(c2.updates) > 0 and float(c2.pairs) > 0 and 0.0 <= float(c2.drop) <= 3.0
assert "drop_per_critic_adaptive" in history[-1]
print("OK")
