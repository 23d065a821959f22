"""Networks (ensemble layout, exact squashed log-density) and the pure TQC update."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tqc_jax.core import networks
from tqc_jax.config import ConfigError, TQCConfig
from tqc_jax.agents.common import Batch
from tqc_jax.agents.tqc import TQC


def small_cfg(**kw):
    base = dict(n_quantiles=5, n_critics=3, drop_per_critic=1, actor_hidden=(16,), critic_hidden=(16,))
    base.update(kw)
    return TQCConfig(**base)


def test_ensemble_params_have_leading_axis_and_differ():
    ens = networks.make_critic_ensemble(n_critics=4, n_quantiles=7, hidden=(8, 8))
    params = ens.init(jax.random.PRNGKey(0), jnp.zeros((1, 3)), jnp.zeros((1, 2)))
    for leaf in jax.tree_util.tree_leaves(params):
        assert leaf.shape[0] == 4
    assert networks.ensemble_size(params) == 4
    out = ens.apply(params, jnp.ones((5, 3)), jnp.ones((5, 2)))
    assert out.shape == (4, 5, 7)
    kernel = params["params"]["MLP_0"]["Dense_0"]["kernel"]
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.allclose(kernel[i], kernel[j]), "critics must be initialised independently"
            assert not np.allclose(out[i], out[j])


def test_tanh_log_det_matches_naive_formula():
    u = jnp.linspace(-3.0, 3.0, 13)[:, None]
    naive = np.log(1.0 - np.tanh(np.asarray(u, np.float64)) ** 2)[:, 0]
    np.testing.assert_allclose(networks.tanh_log_det(u), naive, rtol=1e-5, atol=1e-5)
    # Stays finite where 1 - tanh^2 underflows in float32.
    assert np.isfinite(networks.tanh_log_det(jnp.array([[30.0], [-30.0]]))).all()


def test_squashed_log_prob_is_a_density():
    # 1-D: integrate exp(log pi(a)) over a in (-1, 1) numerically; a density integrates to 1.
    mean, log_std = jnp.array([[0.3]]), jnp.array([[-0.5]])
    a = np.linspace(-0.999999, 0.999999, 200001)
    u = np.arctanh(a)
    logp = (networks.gaussian_log_prob(jnp.asarray(u[:, None]), mean, log_std)
            - networks.tanh_log_det(jnp.asarray(u[:, None])))
    integral = np.trapezoid(np.exp(np.asarray(logp, np.float64)), a)
    assert integral == pytest.approx(1.0, abs=2e-3)


def test_sample_action_log_prob_consistent():
    mean = jnp.array([[0.2, -1.0]])
    log_std = jnp.array([[-1.0, 0.5]])
    a, logp = networks.sample_action(mean, log_std, jax.random.PRNGKey(3))
    u = jnp.arctanh(jnp.clip(a, -1 + 1e-6, 1 - 1e-6))
    expect = networks.gaussian_log_prob(u, mean, log_std) - networks.tanh_log_det(u)
    np.testing.assert_allclose(logp, expect, rtol=1e-3, atol=1e-3)
    assert np.all(np.abs(a) < 1)


def test_actor_clamps_log_std():
    actor = networks.TanhGaussianActor(action_size=2, hidden=(4,), log_std_min=-1.0, log_std_max=0.5)
    p = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 3)))
    p = jax.tree_util.tree_map(lambda x: x * 1000.0, p)
    _, log_std = actor.apply(p, 10 * jnp.ones((4, 3)))
    assert float(log_std.min()) >= -1.0 and float(log_std.max()) <= 0.5


def _batch(key, b=32, d=4, a=2):
    ks = jax.random.split(key, 4)
    return Batch(
        obs=jax.random.normal(ks[0], (b, d)),
        action=jax.random.uniform(ks[1], (b, a), minval=-1, maxval=1),
        reward=jax.random.normal(ks[2], (b,)),
        terminated=(jax.random.uniform(ks[3], (b,)) < 0.2).astype(jnp.float32),
        next_obs=jax.random.normal(ks[0], (b, d)) + 0.1,
    )


def test_update_is_pure_and_changes_everything_expected():
    agent = TQC(small_cfg(), obs_size=4, action_size=2)
    s0 = agent.init(jax.random.PRNGKey(0))
    upd = jax.jit(agent.update)
    batch = _batch(jax.random.PRNGKey(1))
    s1, m1 = upd(s0, batch, jax.random.PRNGKey(2))
    s1b, m1b = upd(s0, batch, jax.random.PRNGKey(2))
    jax.tree_util.tree_map(np.testing.assert_array_equal, s1, s1b)  # same inputs, same outputs
    assert int(s1.step) == 1
    for name in ("actor_params", "critic_params", "target_critic_params"):
        before = jax.tree_util.tree_leaves(getattr(s0, name))
        after = jax.tree_util.tree_leaves(getattr(s1, name))
        assert any(not np.allclose(x, y) for x, y in zip(before, after)), name
    assert float(s1.log_alpha) != float(s0.log_alpha)
    for v in m1.values():
        assert np.isfinite(v)
    # Polyak: target' = (1 - tau) target + tau critic'
    tau = agent.cfg.tau
    for t0, t1, c1 in zip(*(jax.tree_util.tree_leaves(x) for x in (s0.target_critic_params, s1.target_critic_params, s1.critic_params))):
        np.testing.assert_allclose(t1, (1 - tau) * t0 + tau * c1, rtol=1e-5, atol=1e-6)


def test_update_many_matches_sequential_updates():
    agent = TQC(small_cfg(), obs_size=4, action_size=2)
    s0 = agent.init(jax.random.PRNGKey(0))
    batches = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[_batch(jax.random.PRNGKey(i)) for i in range(3)])
    key = jax.random.PRNGKey(9)
    s_scan, m = jax.jit(agent.update_many)(s0, batches, key)
    s = s0
    for i, k in enumerate(jax.random.split(key, 3)):
        s, _ = agent.update(s, jax.tree_util.tree_map(lambda x: x[i], batches), k)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6), s_scan, s)
    assert int(s_scan.step) == 3 and set(m) == set(agent.metric_shapes())


def test_n_critics_comes_from_params():
    for c in (1, 2, 5):
        agent = TQC(small_cfg(n_critics=c), obs_size=4, action_size=2)
        s = agent.init(jax.random.PRNGKey(0))
        assert networks.ensemble_size(s.critic_params) == c
        assert agent.critic_atoms(s, jnp.zeros((3, 4)), jnp.zeros((3, 2))).shape == (c, 3, 5)


def test_two_seeds_give_different_params():
    agent = TQC(small_cfg(), obs_size=4, action_size=2)
    a = jax.tree_util.tree_leaves(agent.init(jax.random.PRNGKey(0)).actor_params)
    b = jax.tree_util.tree_leaves(agent.init(jax.random.PRNGKey(1)).actor_params)
    assert any(not np.allclose(x, y) for x, y in zip(a, b))


def test_target_entropy_default_is_minus_action_dim():
    assert TQC(small_cfg(), 4, 3).target_entropy == -3.0
    assert TQC(small_cfg(target_entropy=-0.5), 4, 3).target_entropy == -0.5


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("drop_per_critic", 5, "drop_per_critic must be smaller than n_quantiles=5, got 5"),
        ("drop_per_critic", -1, "drop_per_critic must be a non-negative integer, got -1"),
        ("actor_drop_per_critic", 7, "actor_drop_per_critic"),
        ("n_quantiles", 0, "n_quantiles must be a positive integer, got 0"),
        ("n_critics", -2, "n_critics must be a positive integer, got -2"),
        ("critic_hidden", (256, 0), "critic_hidden"),
        ("actor_hidden", (), "actor_hidden"),
        ("gamma", 1.5, "gamma must be in"),
        ("tau", 0.0, "tau must be in"),
        ("actor_lr", -1e-3, "actor_lr must be a positive finite number, got -0.001"),
        ("kappa", float("nan"), "kappa"),
        ("activation", "sigmoid", "activation"),
        ("truncation", "heap", "TQCConfig.truncation must be one of sort, top_k; got 'heap'"),
        ("compute_dtype", "float16", "TQCConfig.compute_dtype must be one of float32, bfloat16; got 'float16'"),
    ],
)
def test_invalid_agent_settings_name_field_and_value(field, value, match):
    with pytest.raises(ConfigError, match=match.replace("(", r"\(").replace(")", r"\)")):
        dataclasses.replace(small_cfg(), **{field: value})


def test_sac_config_rejects_bad_compute_dtype():
    from tqc_jax.config import SACConfig

    with pytest.raises(ConfigError, match="SACConfig.compute_dtype must be one of float32, bfloat16; got 'bf16'"):
        SACConfig(compute_dtype="bf16")


def test_top_k_update_matches_sort_update():
    batches = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[_batch(jax.random.PRNGKey(i)) for i in range(3)])
    out = {}
    for t in ("sort", "top_k"):
        agent = TQC(small_cfg(truncation=t, actor_drop_per_critic=1), obs_size=4, action_size=2)
        out[t] = jax.jit(agent.update_many)(agent.init(jax.random.PRNGKey(0)), batches, jax.random.PRNGKey(9))
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), out["sort"], out["top_k"])


def _dot_dtypes(fn, *args):
    text = str(jax.make_jaxpr(fn)(*args))
    return {line.split("dot_general")[0].split(":")[-1].strip().split("[")[0] for line in text.splitlines()
            if "dot_general" in line}


@pytest.mark.slow  # ~16 s; the smoke tier keeps test_bfloat16_update_stays_close_to_float32 (and the bf16 export)
def test_bfloat16_networks_compute_in_bf16_with_float32_params_and_outputs():
    from tqc_jax.agents.sac import SAC
    from tqc_jax.config import SACConfig

    obs, act = jnp.ones((3, 4)), jnp.zeros((3, 2))
    for agent in (TQC(small_cfg(compute_dtype="bfloat16", critic_layer_norm=True), 4, 2),
                  SAC(SACConfig(actor_hidden=(16,), critic_hidden=(16,), compute_dtype="bfloat16"), 4, 2)):
        s = agent.init(jax.random.PRNGKey(0))
        for leaf in jax.tree_util.tree_leaves((s.actor_params, s.critic_params, s.target_critic_params)):
            assert leaf.dtype == jnp.float32
        mean, log_std = agent.actor.apply(s.actor_params, obs)
        atoms = agent.critic.apply(s.critic_params, obs, act)
        assert mean.dtype == log_std.dtype == atoms.dtype == jnp.float32
        assert _dot_dtypes(lambda p: agent.critic.apply(p, obs, act), s.critic_params) == {"bf16"}
        assert _dot_dtypes(lambda p: agent.actor.apply(p, obs), s.actor_params) == {"bf16"}
        s1, m = jax.jit(agent.update)(s, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
        for leaf in jax.tree_util.tree_leaves((s1.actor_params, s1.critic_params, s1.actor_opt, s1.critic_opt)):
            assert leaf.dtype in (jnp.float32, jnp.int32)
        assert all(np.isfinite(v) and np.asarray(v).dtype == np.float32 for v in m.values())
    # float32 (the default) has no bf16 anywhere
    agent = TQC(small_cfg(), 4, 2)
    s = agent.init(jax.random.PRNGKey(0))
    assert _dot_dtypes(lambda p: agent.critic.apply(p, obs, act), s.critic_params) == {"f32"}


def test_bfloat16_update_stays_close_to_float32():
    metrics = {}
    for dt in ("float32", "bfloat16"):
        agent = TQC(small_cfg(compute_dtype=dt), 4, 2)
        _, metrics[dt] = jax.jit(agent.update)(agent.init(jax.random.PRNGKey(0)), _batch(jax.random.PRNGKey(1)),
                                               jax.random.PRNGKey(2))
    for k in ("critic_loss", "q_mean", "target_mean"):
        np.testing.assert_allclose(metrics["bfloat16"][k], metrics["float32"][k], rtol=0.05, atol=0.02)
