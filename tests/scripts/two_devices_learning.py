"""Two fake CPU devices: the 2-device run learns the counting env's known Q values like the 1-device run
(tests/test_parallel.py::test_two_devices_learn_the_known_q_values).

Run in a process started with XLA_FLAGS=--xla_force_host_platform_device_count=2; prints OK when it does.
"""

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
import jax
import jax.numpy as jnp
import numpy as np

import toy_envs
from tiny import counting_cfg
from tqc_jax.training.parallel import DataParallelTrainer

assert jax.device_count() == 2, jax.devices()
devs = jax.devices()

# The counting env that terminates at step 5 (gamma 0.9, reward 1): Q(t=0) = 4.0951 and Q(t=4) = 1.
# The 2-device run learns the same values as the 1-device run (same code, one device).
ccfg = counting_cfg(total_steps=4 * 100 * 5)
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
