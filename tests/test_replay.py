"""The replay buffer as one bundle (`tqc_jax.data.replay`): the loop reaches the buffer only through it, and a
sample is the ring buffer's entries laid out as (n_batches, batch_size) network inputs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tqc_jax.config import BufferConfig, HerConfig, LoopConfig, TQCConfig, TrainConfig
from tqc_jax.data import buffer as rb
from tqc_jax.data.replay import ReplayBuffer, make_her_buffer
from tqc_jax.training.loop import Loop


def encoded_step(t, envs_=3):
    """Vector step t: entry (t, e) has obs [10 t + e, 0], action -(10 t + e), reward 10 t + e, next obs + 0.5."""
    v = 10.0 * t + jnp.arange(envs_, dtype=jnp.float32)
    return {"obs": jnp.stack([v, 0 * v], 1), "action": -v[:, None], "reward": v, "terminated": jnp.zeros(envs_),
            "truncated": jnp.zeros(envs_), "next_obs": jnp.stack([v + 0.5, 0 * v], 1)}


def test_uniform_bundle_samples_stored_entries_as_batches():
    # 4 rows x 3 envs, 6 vector steps written: rows hold steps 2..5 (steps 0 and 1 overwritten)
    replay = make_her_buffer(rb.plan(12, 3, jnp.zeros(2), 1), jnp.zeros(2), 1, batch_size=5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        replay.sample = None
    state = replay.init()
    add = jax.jit(replay.add)
    for t in range(6):
        state = add(state, encoded_step(t), jnp.zeros(3))
    batch = jax.jit(replay.sample, static_argnums=2)(state, jax.random.PRNGKey(0), 4)
    assert batch.obs.shape == (4, 5, 2) and batch.action.shape == (4, 5, 1) and batch.reward.shape == (4, 5)
    v = np.asarray(batch.reward)
    t, e = v // 10, v % 10
    assert set(np.unique(t)) <= {2, 3, 4, 5} and set(np.unique(e)) <= {0, 1, 2}
    np.testing.assert_array_equal(np.asarray(batch.obs[..., 0]), v)  # every field from the same entry
    np.testing.assert_array_equal(np.asarray(batch.action[..., 0]), -v)
    np.testing.assert_array_equal(np.asarray(batch.next_obs[..., 0]), v + 0.5)
    # the same draws as the buffer's own sampling (key split as the bundle does it)
    t_ref, e_ref = rb.sample_indices(state, jax.random.split(jax.random.PRNGKey(0))[0], 20)
    np.testing.assert_array_equal(v.reshape(-1), 10.0 * np.asarray(t_ref) + np.asarray(e_ref))


def test_her_needs_the_env():
    with pytest.raises(ValueError, match="compute_reward"):
        make_her_buffer(rb.plan(12, 3, jnp.zeros(2), 1), jnp.zeros(2), 1, 5, her=HerConfig())


def test_the_loop_reaches_the_buffer_only_through_its_bundle():
    """A bundle that counts its calls replaces the loop's: tracing a chunk (training and evaluation) calls its
    `add` and `sample`, and the carry holds the state its `init` made."""
    agent = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(8,), critic_hidden=(8,))
    cfg = TrainConfig(env="toy_point_goal", agent=agent, buffer=BufferConfig(capacity=400),
                      loop=LoopConfig(num_envs=4, batch_size=8, steps_per_chunk=5, num_eval_envs=4))
    loop = Loop(cfg, env=envs.make("toy_point_goal"))
    calls = []
    real = loop.replay

    def counted(name):
        fn = getattr(real, name)
        return lambda *a: calls.append(name) or fn(*a)

    loop.replay = ReplayBuffer(plan=real.plan, init=counted("init"), add=counted("add"), sample=counted("sample"),
                               end_episodes=real.end_episodes)
    carry = jax.eval_shape(loop.init, jax.random.PRNGKey(0))
    assert calls == ["init"]
    jax.eval_shape(lambda c: loop.chunk(c, True, True, jax.random.PRNGKey(1)), carry)
    assert sorted(calls) == ["add", "init", "sample"]
