"""HER index rules: goals only from the same env and episode (also after wrap-around), the exact relabeled
fraction, and rewards recomputed with the env's compute_reward."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tqc_jax.data import buffer as rb
from tqc_jax.data import her
from tqc_jax.config import HerConfig


class EncodedGoalEnv:
    """compute_reward / compute_terminated only; goals are 3-vectors (env, episode, step) encoded exactly."""

    def compute_reward(self, ag, dg):
        return -(jnp.linalg.norm(ag - dg, axis=-1) > 0.1).astype(jnp.float32)

    def compute_terminated(self, ag, dg):
        return jnp.zeros(ag.shape[:-1], jnp.float32)


def _fill(rows, envs, steps, done_p, seed):
    """Inserts `steps` vector steps whose achieved goal after step t of env e in episode k is (e, k, t)."""
    rng = np.random.default_rng(seed)
    done_seq = rng.random((steps, envs)) < done_p
    obs0 = {"observation": jnp.zeros(2), "achieved_goal": jnp.zeros(3), "desired_goal": jnp.zeros(3)}
    p = rb.plan(rows * envs, envs, obs0, 1)
    state = rb.init(p, obs0, 1)
    add = jax.jit(rb.add)
    ep = np.zeros(envs)
    for t in range(steps):
        e = np.arange(envs, dtype=np.float32)
        ag_next = np.stack([e, ep, np.full(envs, t)], 1).astype(np.float32)
        ag_prev = np.stack([e, ep, np.full(envs, t - 1)], 1).astype(np.float32)
        goal = np.full((envs, 3), -100.0, np.float32)  # the episode's "real" goal: never reached
        tr = {
            "obs": {"observation": np.stack([ep, np.full(envs, t)], 1).astype(np.float32), "achieved_goal": ag_prev, "desired_goal": goal},
            "action": np.zeros((envs, 1), np.float32),
            "reward": -np.ones(envs, np.float32),
            "terminated": np.zeros(envs, np.float32),
            "truncated": done_seq[t].astype(np.float32),
            "next_obs": {"observation": np.stack([ep, np.full(envs, t + 1)], 1).astype(np.float32), "achieved_goal": ag_next, "desired_goal": goal},
        }
        state = add(state, tr, jnp.asarray(done_seq[t], jnp.float32))
        ep = ep + done_seq[t]
    return state, done_seq


def _episode_end(done_seq, e, t, now):
    for s in range(t, now + 1):
        if done_seq[s, e]:
            return s
    return now


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("seed", [0, 1])
def test_goals_come_from_same_env_and_episode_after_wraparound(strategy, seed):
    rows, envs, steps = 16, 5, 61  # almost four laps
    state, done_seq = _fill(rows, envs, steps, 0.15, seed)
    cfg = HerConfig(strategy=strategy, n_sampled_goal=4)
    n = 4000
    t, e = rb.sample_indices(state, jax.random.PRNGKey(seed), n)
    data = rb.gather(state, t, e)
    out, mask = jax.jit(lambda d, t, e, k: her.relabel(state, d, t, e, k, cfg, EncodedGoalEnv()))(
        data, t, e, jax.random.PRNGKey(100 + seed)
    )
    t, e, mask = np.asarray(t), np.asarray(e), np.asarray(mask)
    goal = np.asarray(out["obs"]["desired_goal"])
    next_goal = np.asarray(out["next_obs"]["desired_goal"])
    episode = np.asarray(out["obs"]["observation"])[:, 0]
    oldest, now = steps - rows, steps - 1
    assert mask.sum() == round(n * 0.8)
    for i in np.nonzero(mask)[0]:
        ge, gk, gt = goal[i]
        assert ge == e[i], "goal from another env"
        assert gk == episode[i], "goal from another episode"
        assert oldest <= gt <= now, "goal from an overwritten step"
        end = _episode_end(done_seq, e[i], t[i], now)
        if strategy == "future":
            assert t[i] <= gt <= end
        elif strategy == "final":
            assert gt == end
        else:
            assert gt <= end
    np.testing.assert_array_equal(goal, next_goal)
    # Unrelabeled entries keep the episode's own goal and reward.
    np.testing.assert_array_equal(goal[~mask], -100.0)
    np.testing.assert_array_equal(np.asarray(out["reward"])[~mask], -1.0)


def test_future_covers_whole_remaining_episode():
    # One env, episodes of length 4 exactly (done every 4th step), big buffer: from t = 0 the future goal
    # step is uniform on {0, 1, 2, 3}.
    rows, envs = 64, 1
    obs0 = {"observation": jnp.zeros(2), "achieved_goal": jnp.zeros(3), "desired_goal": jnp.zeros(3)}
    state = rb.init(rb.plan(rows, 1, obs0, 1), obs0, 1)
    add = jax.jit(rb.add)
    for tt in range(12):
        tr = {"obs": obs0, "next_obs": dict(obs0, achieved_goal=jnp.array([0.0, tt // 4, tt], jnp.float32)),
              "action": jnp.zeros(1), "reward": 0.0, "terminated": 0.0, "truncated": float(tt % 4 == 3)}
        tr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32)[None], tr)
        state = add(state, tr, jnp.asarray([tt % 4 == 3], jnp.float32))
    t = jnp.full((20000,), 4, jnp.int32)  # step 4 = first step of the second episode (steps 4..7)
    e = jnp.zeros((20000,), jnp.int32)
    tg = np.asarray(her.goal_steps(state, t, e, jax.random.PRNGKey(0), "future"))
    assert set(np.unique(tg)) == {4, 5, 6, 7}
    assert np.abs(np.bincount(tg)[4:] - 5000).max() < 300
    tg_ep = np.asarray(her.goal_steps(state, t + 2, e, jax.random.PRNGKey(1), "episode"))
    assert set(np.unique(tg_ep)) == {4, 5, 6, 7}
    assert set(np.unique(np.asarray(her.goal_steps(state, t, e, jax.random.PRNGKey(2), "final")))) == {7}


@pytest.mark.parametrize("k,n,expected", [(4, 256, 205), (1, 100, 50), (0, 64, 0), (3, 10, 8)])
def test_relabeled_fraction_is_k_over_k_plus_1(k, n, expected):
    # round(n * k / (k + 1)): 256 * 0.8 = 204.8 -> 205; 100 * 0.5 = 50; 0; 10 * 0.75 = 7.5 -> 8 (round half to even)
    assert her.n_relabeled(n, HerConfig(n_sampled_goal=k)) == expected


def test_relabeled_rewards_equal_compute_reward():
    state, _ = _fill(8, 3, 30, 0.2, 5)
    t, e = rb.sample_indices(state, jax.random.PRNGKey(0), 512)
    data = rb.gather(state, t, e)
    env = EncodedGoalEnv()
    out, mask = her.relabel(state, data, t, e, jax.random.PRNGKey(1), HerConfig("future", 4), env)
    expect = env.compute_reward(out["next_obs"]["achieved_goal"], out["obs"]["desired_goal"])
    np.testing.assert_array_equal(np.asarray(out["reward"])[np.asarray(mask)], np.asarray(expect)[np.asarray(mask)])
    # Goals equal to the next achieved goal (t' = t) give reward 0; some of each must occur.
    r = np.asarray(out["reward"])[np.asarray(mask)]
    assert (r == 0).any() and (r == -1).any()


def test_unknown_strategy_is_rejected():
    from tqc_jax.config import ConfigError

    with pytest.raises(ConfigError, match="strategy must be one of"):
        HerConfig(strategy="futur")


def test_relabeled_terminations_use_compute_terminated():
    # An env that terminates on success: a relabeled goal equal to the next achieved goal (t' = t) is
    # reached, so the entry must become terminated = 1 with reward 0; the others keep their stored flags.
    from toy_envs import PointGoalEnv

    env = PointGoalEnv(terminate_on_success=True)
    state, _ = _fill(8, 3, 30, 0.2, 7)
    t, e = rb.sample_indices(state, jax.random.PRNGKey(0), 512)
    data = rb.gather(state, t, e)
    out, mask = her.relabel(state, data, t, e, jax.random.PRNGKey(3), HerConfig("future", 4), env)
    mask = np.asarray(mask)
    ag = out["next_obs"]["achieved_goal"]
    dg = out["obs"]["desired_goal"]
    expect = np.asarray(env.compute_terminated(ag, dg))
    np.testing.assert_array_equal(np.asarray(out["terminated"])[mask], expect[mask])
    np.testing.assert_array_equal(np.asarray(out["terminated"])[~mask], 0.0)
    assert expect[mask].sum() > 0


def test_the_loop_samples_finished_episodes_only_when_asked(monkeypatch):
    import envs
    from tqc_jax.config import BufferConfig, LoopConfig, TQCConfig, TrainConfig
    from tqc_jax.training.loop import Loop

    calls = []
    real = rb.sample_finished_indices
    monkeypatch.setattr(rb, "sample_finished_indices", lambda *a: calls.append(1) or real(*a))
    agent = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(8,), critic_hidden=(8,))
    for episodes, want in (("all", 0), ("finished", 1)):
        cfg = TrainConfig(env="toy_point_goal", agent=agent, her=HerConfig("future", 4, episodes=episodes),
                          buffer=BufferConfig(capacity=400), loop=LoopConfig(num_envs=4, batch_size=8))
        loop = Loop(cfg, env=envs.make("toy_point_goal"))
        carry = loop.init(jax.random.PRNGKey(0))
        jax.eval_shape(lambda b, k: loop.replay.sample(b, k, 2), carry.buffer, jax.random.PRNGKey(1))
        assert len(calls) == want, episodes
    with pytest.raises(Exception, match="HerConfig.episodes must be all or finished; got 'open'"):
        HerConfig(episodes="open")
