"""`evaluation.rollout`, the one masked rollout: hand-worked alive masks, accumulations and per-step records."""

import jax
import jax.numpy as jnp
import numpy as np

import toy_envs
from envs import TimeLimit
from envs.core import Env, make_state
from tqc_jax.training.evaluation import episode_sums, rollout, rollout_episodes


class RampEnv(Env):
    """data t (a float); each step t += 1, reward = the new t, terminated once t >= 3; obs = [t]. Never resets
    itself, so steps after the end go on (the rollout must mask them)."""

    name = "ramp"
    episode_length = 1000
    action_size = 1

    def reset(self, key):
        return self.start(jnp.zeros(()))

    def start(self, t):
        return make_state({"t": t}, t[None], info={"is_success": jnp.zeros(())})

    def step(self, state, action):
        t = state.data["t"] + 1.0
        return make_state({"t": t}, t[None], reward=t, terminated=(t >= 3).astype(jnp.float32),
                          info={"is_success": t * 0.1})


def test_rollout_masks_after_the_end_accumulates_and_records_by_hand():
    env = RampEnv()
    # two envs starting at t = 0 and t = 1: they terminate after 3 and 2 steps
    state = jax.vmap(env.start)(jnp.array([0.0, 1.0]))
    xs = jnp.arange(5, dtype=jnp.float32) * 100.0

    def act(s, t, x):
        return jnp.full((2, 1), x), s.obs[:, 0] * 10.0  # aux: 10 t before the step

    def record(acc, step):
        out = {"t": step.t, "alive": step.alive, "ending": step.ending, "action": step.action[:, 0], "aux": step.aux,
               "reward": step.next.reward}
        return episode_sums(acc, step), out

    zeros = jnp.zeros((2,))
    (ret, length, success), out, alive = jax.jit(
        lambda s: rollout(jax.vmap(env.step), s, act, record, (zeros, zeros, zeros), 5, xs=xs))(state)
    out = jax.device_get(out)
    np.testing.assert_array_equal(out["t"], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(out["alive"], [[1, 1], [1, 1], [1, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(out["ending"], [[0, 0], [0, 1], [1, 0], [0, 0], [0, 0]])
    np.testing.assert_array_equal(out["action"], [[0, 0], [100, 100], [200, 200], [300, 300], [400, 400]])
    np.testing.assert_array_equal(out["aux"], [[0, 10], [10, 20], [20, 30], [30, 40], [40, 50]])
    np.testing.assert_array_equal(out["reward"], [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]])  # stepped on, masked
    np.testing.assert_array_equal(ret, [1 + 2 + 3, 2 + 3])  # the accumulation stops at the end
    np.testing.assert_array_equal(length, [3, 2])
    np.testing.assert_allclose(success, [0.3, 0.3], rtol=1e-6)  # is_success of the last step: t = 3 for both
    np.testing.assert_array_equal(alive, [0, 0])


def test_rollout_of_one_state_and_truncation():
    env = TimeLimit(toy_envs.CountingEnv(), 2)  # never terminates: the time limit truncates after 2 steps
    s0 = env.reset(jax.random.PRNGKey(0))

    def record(acc, step):
        return acc + step.alive * step.next.reward, (step.alive, step.ending, step.next.truncated)

    acc, (alive, ending, truncated), final = rollout(env.step, s0, lambda s, t, x: (jnp.zeros((1,)), None), record,
                                                     jnp.zeros(()), 4)
    np.testing.assert_array_equal(alive, [1, 1, 0, 0])
    np.testing.assert_array_equal(ending, [0, 1, 0, 0])
    np.testing.assert_array_equal(truncated[:2], [0, 1])
    assert float(acc) == 2.0 and float(final) == 0.0


def test_rollout_episodes_by_hand():
    env = TimeLimit(toy_envs.CountingEnv(episode_length=1000, terminate_at=3), 6)
    ep = jax.device_get(rollout_episodes(env, lambda o: o[:, :1], jax.random.PRNGKey(0), 2))
    np.testing.assert_array_equal(ep["return"], [3, 3])  # reward 1 per step, terminated at the third
    np.testing.assert_array_equal(ep["length"], [3, 3])
    np.testing.assert_array_equal(ep["success"], [0, 0])  # an env without is_success
