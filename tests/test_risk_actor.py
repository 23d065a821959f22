"""The risk-aware actor (`TQCConfig.risk_alpha`): validation, the default as the mean actor's own program,
and tiny trainings with risk_alpha = 0.25 in every loop mode (single Trainer, SeedTrainer, DataParallelTrainer
on one device, host env), with HER on the goal toy env."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
from close import RUN, assert_close
from tqc_jax.core import losses
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main
from tqc_jax.config import ConfigError, NormalizerConfig, TQCConfig, TrainConfig
from tqc_jax.training.programs import Trainer, flags

AGENT = tiny.TQC


def cfg(risk_alpha=None, env="toy_point_goal", **loop) -> TrainConfig:
    agent = AGENT if risk_alpha is None else dataclasses.replace(AGENT, risk_alpha=risk_alpha)
    return tiny.goal_cfg(env, agent, **{"seed": 1, **loop})


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def program_text(trainer) -> str:
    """The chunk program as JAX lowers it for the run's first carry (StableHLO, no source locations): equal
    texts are one program, which XLA compiles to the same executable."""
    carry = trainer.init()
    return trainer.chunk_program.lower(carry, *flags(True, False), trainer.eval_keys(0)).as_text()


def assert_bit_identical(a, b):
    """Exact: only for two runs of one program (`program_text` equal) on the same inputs."""
    la, lb = leaves(a), leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(x, y)


def run_chunks(trainer, n=3):
    carry = trainer.init()
    metrics = None
    for _ in range(n):
        carry, metrics = trainer.chunk(carry)
    return carry, jax.device_get(metrics)


# ----------------------------------------------------------------------------------------- config
@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, float("nan")])
def test_bad_risk_alpha_is_a_one_line_config_error(bad):
    with pytest.raises(ConfigError, match=r"TQCConfig.risk_alpha must be in \(0.0, 1.0\], got " + repr(bad)) as e:
        TQCConfig(risk_alpha=bad)
    assert "\n" not in str(e.value)


def test_risk_alpha_refuses_actor_drop_per_critic():
    with pytest.raises(ConfigError, match="risk_alpha=0.5 < 1 does not combine with actor_drop_per_critic=1"):
        TQCConfig(risk_alpha=0.5, actor_drop_per_critic=1)
    TQCConfig(risk_alpha=1.0, actor_drop_per_critic=1)  # the default level combines with everything
    TQCConfig(risk_alpha=0.5, actor_drop_per_critic=0)


def test_bad_risk_alpha_through_the_cli(capsys, tmp_path):
    rc = train_main(["--env", "toy_counting", "--agent.risk-alpha", "0", "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert rc == EXIT_BAD_INPUT
    assert err == "error: TQCConfig.risk_alpha must be in (0.0, 1.0], got 0.0"
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------------------------- bit identity
def mean_actor_loss(alpha, log_prob, atoms, drop_per_critic=0):
    """The mean-of-atoms actor loss with no risk_alpha branch: what `losses.actor_loss` must equal at risk_alpha 1."""
    if drop_per_critic:
        q = jnp.mean(losses.truncated_target_atoms(atoms, drop_per_critic), axis=-1)
    else:
        q = jnp.mean(atoms, axis=(1, 2))
    return jnp.mean(jax.lax.stop_gradient(alpha) * log_prob - q)


@pytest.mark.parametrize("actor_drop", [0, pytest.param(1, marks=pytest.mark.slow)])  # one in the smoke tier
def test_risk_alpha_1_is_bit_identical_to_the_mean_actor(monkeypatch, actor_drop):
    """risk_alpha = 1.0 adds nothing to the program: it lowers to the same program text as a config that does not
    name risk_alpha at all, and as the update with `mean_actor_loss` patched in; so three chunks (100 HER
    updates) of each give exactly the same carry (one program, the same inputs: exact float equality holds)."""
    c = cfg(1.0)
    c = c.replace(agent=dataclasses.replace(c.agent, actor_drop_per_critic=actor_drop))
    trainer = Trainer(c)
    text = program_text(trainer)
    new, m_new = run_chunks(trainer)
    default = cfg()
    default = default.replace(agent=dataclasses.replace(default.agent, actor_drop_per_critic=actor_drop))
    default_trainer = Trainer(default)
    assert program_text(default_trainer) == text
    assert_bit_identical(new, run_chunks(default_trainer)[0])
    import tqc_jax.agents.tqc.agent

    def patched(alpha, log_prob, atoms, drop_per_critic=0, truncation="sort", risk_alpha=1.0):
        assert risk_alpha == 1.0 and truncation == "sort"
        return mean_actor_loss(alpha, log_prob, atoms, drop_per_critic)

    monkeypatch.setattr(tqc_jax.agents.tqc.agent.losses, "actor_loss", patched)
    patched_trainer = Trainer(c)
    assert program_text(patched_trainer) == text
    old, m_old = run_chunks(patched_trainer)
    assert_bit_identical(new, old)
    assert m_new == m_old and m_new["updates"] > 0


# ------------------------------------------------------------------------------------- loop modes
@pytest.fixture(scope="module")
def mean_run():
    return run_chunks(Trainer(cfg(1.0)))


def check_trained(agent, metrics, reference_agent):
    assert metrics["updates"] > 0
    for k in ("critic_loss", "actor_loss", "alpha", "q_mean", "entropy"):
        assert np.isfinite(metrics[k]), k
    assert all(np.isfinite(x).all() for x in leaves(agent))
    # risk_alpha changes the actor's gradient, so the parameters leave the mean actor's path.
    a = leaves(agent.actor_params)
    b = leaves(reference_agent.actor_params)
    assert any(not np.allclose(x, y) for x, y in zip(a, b))


def test_risk_alpha_trains_single(mean_run):
    trainer = Trainer(cfg(0.25))
    carry, history = trainer.train()
    assert trainer.env_steps(carry) == 300 and int(carry.agent.step) > 0
    check_trained(carry.agent, history[-1], mean_run[0].agent)
    assert "eval_success" in history[-1]


@pytest.mark.slow  # ~17 s; the smoke tier keeps test_risk_alpha_trains_single
def test_risk_alpha_trains_seeds(mean_run):
    from tqc_jax.training.programs import SeedTrainer, select_seed

    st = SeedTrainer(Trainer(cfg(0.25)), 2)
    carry, histories = st.train()
    assert st.env_steps(carry) == 300
    for i, h in enumerate(histories):
        assert h[-1]["seed"] == st.seeds[i]
        other = mean_run[0].agent if i == 0 else select_seed(carry.agent, 0)  # same seed at risk_alpha 1, or the other seed
        check_trained(select_seed(carry.agent, i), h[-1], other)


@pytest.mark.slow  # the smoke tier trains risk_alpha single and vmapped over seeds
def test_risk_alpha_trains_data_parallel_one_device(mean_run):
    from tqc_jax.training.parallel import DataParallelTrainer

    dp = DataParallelTrainer(cfg(0.25), devices=jax.devices()[:1])
    carry, metrics = run_chunks(dp)
    single, m_single = run_chunks(Trainer(cfg(0.25)))
    la, lb = leaves(single), leaves(carry)  # the data-parallel carry has a leading device axis on its keys
    assert len(la) == len(lb)
    for x, y in zip(la, lb):  # two programs (shard_map on one device, plain jit): close.RUN, integers exactly
        assert_close(x, y.reshape(x.shape), **RUN)
    check_trained(single.agent, m_single, mean_run[0].agent)


@pytest.mark.slow  # the smoke tier trains risk_alpha single and vmapped over seeds
def test_risk_alpha_trains_host_env():
    gym = pytest.importorskip("gymnasium")
    del gym
    from tqc_jax.training.host_loop import HostTrainer

    c = cfg(0.25, env="Pendulum-v1", num_envs=2, total_steps=120, steps_per_chunk=60, learning_starts=40)
    c = c.replace(normalizer=NormalizerConfig(enabled=False))
    ht = HostTrainer(c, "Pendulum-v1")
    ref_ht = HostTrainer(c.replace(agent=dataclasses.replace(c.agent, risk_alpha=1.0)), "Pendulum-v1")
    try:
        carry, history = ht.train()
        ref, _ = ref_ht.train()
    finally:
        ht.close()
        ref_ht.close()
    assert int(carry.vec_step) * 2 == 120
    check_trained(carry.agent, history[-1], ref.agent)
