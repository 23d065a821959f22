"""The host-env path: a Gymnasium vector env stepped on the host feeding the device buffer, HER and updates."""

import jax
import numpy as np
import pytest

import tiny
from tqc_jax.config import BufferConfig, HerConfig, LoopConfig, NormalizerConfig, TrainConfig


@pytest.fixture(scope="module")
def reach_run():
    from tqc_jax.training.host_loop import HostTrainer

    cfg = TrainConfig(
        env="FetchReach-v4",
        agent=tiny.TQC,
        her=HerConfig("future", 4), normalizer=NormalizerConfig(enabled=True), buffer=BufferConfig(capacity=1000),
        loop=LoopConfig(num_envs=2, total_steps=240, learning_starts=40, batch_size=32, grad_updates_per_step=2,
                        steps_per_chunk=60, eval_every=120, num_eval_envs=2),
    )
    ht = HostTrainer(cfg, "FetchReach-v4")
    carry, history = ht.train()
    yield ht, carry, history
    ht.close()


def test_host_run_trains_and_evaluates(reach_run):
    ht, carry, history = reach_run
    assert ht.loop.use_her and ht.spec.is_goal_env
    assert [h["env_steps"] for h in history] == [120, 240]
    assert all("eval_success" in h for h in history)
    assert np.isfinite(history[-1]["critic_loss"]) and history[-1]["updates"] > 0
    assert int(carry.buffer.insert_count) == 120


def test_host_buffer_keeps_true_final_obs_and_time_limit_flags(reach_run):
    ht, carry, _ = reach_run
    data = jax.tree_util.tree_map(lambda x: np.asarray(x[:120]), carry.buffer.data)
    trunc = data["truncated"]
    # FetchReach-v4: 50-step time limit, never terminates.
    np.testing.assert_array_equal(np.nonzero(trunc[:, 0])[0], [49, 99])
    np.testing.assert_array_equal(data["terminated"], 0.0)
    nxt, obs = data["next_obs"]["observation"], data["obs"]["observation"]
    # Within an episode the successor is the next step's observation ...
    inside = np.ones(119, bool)
    inside[[49, 99]] = False
    np.testing.assert_allclose(nxt[:-1][inside], obs[1:][inside], atol=1e-6)
    # ... at the time limit it is the true final observation, not the next episode's first one.
    for t in (49, 99):
        assert not np.allclose(nxt[t], obs[t + 1])
        # the final observation continues the episode: the gripper moves at most ~3 cm per step
        assert np.abs(nxt[t][:, :3] - obs[t][:, :3]).max() < 0.05
    # Goals are fixed within an episode and change at the reset.
    dg = data["obs"]["desired_goal"]
    np.testing.assert_array_equal(dg[0], dg[49])
    assert not np.allclose(dg[49], dg[50])


def test_unknown_gym_id_is_a_clear_error():
    from tqc_jax.training.host_loop import HostTrainer

    with pytest.raises(ValueError, match="unknown Gymnasium env id 'FetchReech-v4'"):
        HostTrainer(TrainConfig(env="x"), "FetchReech-v4")


@pytest.mark.slow  # ~20 s; the smoke tier keeps test_host_run_trains_and_evaluates
def test_resume_ends_the_open_episodes_and_does_not_replay_them(tmp_path):
    """The Gymnasium simulators are not in the checkpoint: a resumed run starts new episodes. Their old
    episodes must end in the buffer where they stopped (else HER draws "future" goals from the next
    episode), and the new ones must not replay the run's opening episodes."""
    import jax.numpy as jnp

    from tqc_jax.data import buffer as rb
    from tqc_jax.data import her
    from tqc_jax.run.checkpoint import Checkpointer
    from tqc_jax.training.host_loop import HostTrainer, train_seed

    cfg = TrainConfig(
        env="FetchReach-v4",
        agent=tiny.TQC,
        her=HerConfig("future", 4), buffer=BufferConfig(capacity=1000),
        loop=LoopConfig(num_envs=2, total_steps=120, learning_starts=20, batch_size=16, grad_updates_per_step=1,
                        steps_per_chunk=30, eval_every=0, num_eval_envs=2, seed=4),
    )
    first = HostTrainer(cfg, "FetchReach-v4")
    carry, _ = first.chunk(first.init())  # 30 vector steps: both envs' first (50-step) episodes are still open
    with Checkpointer(tmp_path / "ck") as ck:
        ck.save(60, carry, {})
    first.close()

    resumed = HostTrainer(cfg, "FetchReach-v4")
    with Checkpointer(tmp_path / "ck") as ck:
        restored, _ = ck.restore(resumed.init())
    carry, _ = resumed.chunk(restored)
    buf = carry.buffer
    assert int(buf.insert_count) == 60
    before_t, before_e = jnp.repeat(jnp.arange(30), 2), jnp.tile(jnp.arange(2), 30)
    start, end = rb.episode_bounds(buf, before_t, before_e)
    np.testing.assert_array_equal(np.asarray(start), 0)
    np.testing.assert_array_equal(np.asarray(end), 29)  # ended at the last step stored before the resume
    goal_t = her.goal_steps(buf, before_t, before_e, jax.random.PRNGKey(0), "future")
    assert int(np.max(np.asarray(goal_t))) <= 29
    start, end = rb.episode_bounds(buf, before_t + 30, before_e)
    np.testing.assert_array_equal(np.asarray(start), 30)
    np.testing.assert_array_equal(np.asarray(end), 59)
    # The envs restarted from the seed of the resume step, not the run's: other goals than its first episodes'.
    dg = np.asarray(buf.data["obs"]["desired_goal"])
    assert not np.allclose(dg[30], dg[0])
    probe = HostTrainer(cfg, "FetchReach-v4")
    obs, _ = probe.vec.reset(seed=train_seed(4, 2, 30))
    probe.close()
    np.testing.assert_array_equal(dg[30], np.asarray(obs["desired_goal"], np.float32))
    resumed.close()
