"""SAC, TD3 and DDPG: their losses by hand, their update rules, and a tiny training run of each."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import toy_envs
from tqc_jax.core import losses
from tqc_jax.agents.common import Batch
from tqc_jax.agents.sac import SAC
from tqc_jax.agents.td3 import DDPG, TD3
from tqc_jax.config import DDPGConfig, LoopConfig, SACConfig, TD3Config, TQCConfig, TrainConfig, agent_config_for
from tqc_jax.training.programs import Trainer


def test_min_q_target_by_hand():
    # Twin critics: next Q = (3, 5) and (4, 2) -> min 3 and 2. alpha 0.5, log pi' = (1, -2) -> alpha log pi' = (0.5, -1)
    # row 0: 1 + 0.9 * (3 - 0.5) = 3.25;  row 1 (terminated): 2
    y = losses.min_q_target(jnp.array([1.0, 2.0]), jnp.array([0.0, 1.0]), jnp.array([[3.0, 5.0], [4.0, 2.0]]),
                            jnp.array([1.0, -2.0]), 0.5, 0.9)
    np.testing.assert_allclose(y, [3.25, 2.0])
    # TD3/DDPG: no entropy term. row 1 not terminated now: 2 + 0.9 * 2 = 3.8
    y = losses.min_q_target(jnp.array([1.0, 2.0]), jnp.array([0.0, 0.0]), jnp.array([[3.0, 5.0], [4.0, 2.0]]),
                            None, 0.0, 0.9)
    np.testing.assert_allclose(y, [1.0 + 2.7, 3.8])


def test_mse_critic_loss_by_hand():
    # q = [[1, 2], [3, 5]], y = (2, 3): critic 0 errors (-1, 0) -> mean sq 0.5; critic 1 errors (0, 2) -> 2.0
    # loss = 0.5 * (0.5 + 2.0) = 1.25
    assert float(losses.mse_critic_loss(jnp.array([[1.0, 2.0], [3.0, 5.0]]), jnp.array([2.0, 3.0]))) == pytest.approx(1.25)


def test_smoothed_target_action_by_hand():
    # a' = 0.9, noise 0.7 clipped to 0.5 -> 1.4 clipped to 1.0; a' = -0.2, noise -0.1 -> -0.3; a' = 0, noise -2 -> -0.5
    out = losses.smoothed_target_action(jnp.array([0.9, -0.2, 0.0]), jnp.array([0.7, -0.1, -2.0]), 0.5)
    np.testing.assert_allclose(out, [1.0, -0.3, -0.5], atol=1e-7)


def _batch(key, b=32, d=4, a=2):
    ks = jax.random.split(key, 4)
    return Batch(obs=jax.random.normal(ks[0], (b, d)), action=jax.random.uniform(ks[1], (b, a), minval=-1, maxval=1),
                 reward=jax.random.normal(ks[2], (b,)), terminated=jnp.zeros((b,)), next_obs=jax.random.normal(ks[3], (b, d)))


SMALL = dict(actor_hidden=(16,), critic_hidden=(16,))


@pytest.mark.parametrize("cls,cfg,n_critics", [(SAC, SACConfig(**SMALL), 2), (TD3, TD3Config(**SMALL), 2),
                                               (DDPG, DDPGConfig(**SMALL), 1)])
def test_critic_counts_and_pure_update(cls, cfg, n_critics):
    agent = cls(cfg, 4, 2)
    s0 = agent.init(jax.random.PRNGKey(0))
    assert jax.tree_util.tree_leaves(s0.critic_params)[0].shape[0] == n_critics
    assert agent.q_values(s0.critic_params, jnp.zeros((3, 4)), jnp.zeros((3, 2))).shape == (3, n_critics)
    upd = jax.jit(agent.update)
    b = _batch(jax.random.PRNGKey(1))
    s1, m = upd(s0, b, jax.random.PRNGKey(2))
    s1b, _ = upd(s0, b, jax.random.PRNGKey(2))
    jax.tree_util.tree_map(np.testing.assert_array_equal, s1, s1b)
    assert all(np.isfinite(v) for v in m.values())
    changed = [not np.allclose(x, y) for x, y in zip(jax.tree_util.tree_leaves(s0.critic_params),
                                                      jax.tree_util.tree_leaves(s1.critic_params))]
    assert any(changed)


def test_td3_delays_actor_and_targets():
    agent = TD3(TD3Config(policy_delay=2, **SMALL), 4, 2)
    s0 = agent.init(jax.random.PRNGKey(0))
    upd = jax.jit(agent.update)
    s1, _ = upd(s0, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    leaves = jax.tree_util.tree_leaves
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))  # noqa: E731
    # step 1 of 2: critic moves, actor and both targets stay
    assert not same(s0.critic_params, s1.critic_params)
    assert same(s0.actor_params, s1.actor_params)
    assert same(s0.target_actor_params, s1.target_actor_params) and same(s0.target_critic_params, s1.target_critic_params)
    s2, _ = upd(s1, _batch(jax.random.PRNGKey(3)), jax.random.PRNGKey(4))
    # step 2: the actor and the targets move; target' = (1 - tau) target + tau * new
    assert not same(s1.actor_params, s2.actor_params)
    for t1, t2, c2 in zip(leaves(s1.target_critic_params), leaves(s2.target_critic_params), leaves(s2.critic_params)):
        np.testing.assert_allclose(t2, (1 - agent.cfg.tau) * t1 + agent.cfg.tau * c2, rtol=1e-5, atol=1e-6)


def test_deterministic_exploration_noise():
    agent = TD3(TD3Config(exploration_noise=0.3, **SMALL), 4, 2)
    s = agent.init(jax.random.PRNGKey(0))
    obs = jnp.zeros((20000, 4))
    det = agent.act(s, obs, deterministic=True)
    noisy = agent.act(s, obs, jax.random.PRNGKey(1))
    np.testing.assert_allclose(np.std(np.asarray(noisy - det), axis=0), 0.3, rtol=0.05)


def test_agent_config_for_copies_shared_fields():
    tqc = TQCConfig(actor_hidden=(64, 64), critic_hidden=(32,), gamma=0.95, tau=0.05, actor_lr=1e-3, n_critics=5)
    sac = agent_config_for("sac", tqc)
    assert sac.actor_hidden == (64, 64) and sac.critic_hidden == (32,) and sac.gamma == 0.95 and sac.n_critics == 2
    td3 = agent_config_for("td3", tqc)
    assert td3.tau == 0.05 and td3.actor_lr == 1e-3


# sac trains in the smoke tier through the CLI (test_cli.py); td3 and ddpg here
@pytest.mark.parametrize("algo", [pytest.param("sac", marks=pytest.mark.slow), "td3", "ddpg"])
def test_tiny_training_run_of_each_algo(algo):
    # Reward 1 per step, episodes truncated at 5 steps, constant observation, gamma 0.9: Q -> 1 / (1 - 0.9) = 10.
    agent = agent_config_for(algo, TQCConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), gamma=0.9, tau=0.05,
                                             critic_lr=1e-3, actor_lr=1e-3))
    if algo == "sac":
        agent = SACConfig(**{**agent.__dict__, "init_alpha": 1e-4, "alpha_lr": 1e-9})
    cfg = TrainConfig(env="counting", algo=algo, agent=agent,
                      loop=LoopConfig(num_envs=4, total_steps=2400, learning_starts=40, batch_size=64,
                                      grad_updates_per_step=4, steps_per_chunk=100, eval_every=0, num_eval_envs=2))
    trainer = Trainer(cfg, env=toy_envs.CountingEnv(episode_length=5, horizon=1e9))
    carry, history = trainer.train()
    assert len(history) == 6 and history[-1]["eval_return"] == pytest.approx(5.0)
    q = trainer.loop.agent.q_values(carry.agent.critic_params, jnp.zeros((1, 2)), jnp.zeros((1, 1)))
    assert 8.0 < float(q.mean()) < 12.0, q
