"""The agent seam: one protocol, one registry, and an algorithm added from this file with one line.

Also: checkpoints written before the agent classes moved (tests/fixtures/ckpt_v1) restore and resume, and
TD3's actor step reads the critic of the same step's critic update (as in the authors' code).
"""

import dataclasses
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import flax.linen as nn
import pytest
from flax import struct

import tiny
from tqc_jax.agents import Agent, registry
from tqc_jax.agents.common import ActorCritic, Batch, mean_over_devices, optimiser_step, scalar_q
from tqc_jax.agents.networks import ActorExport
from tqc_jax.core.networks import make_critic_ensemble
from tqc_jax.run.checkpoint import Checkpointer, CheckpointError
from tqc_jax.cli.main import train_main, train_args_type
from tqc_jax.config import (AgentCommon, ConfigError, DDPGConfig, SACConfig, TD3Config, TQCConfig, TrainConfig,
                            agent_config_for, from_dict)
from tqc_jax.core.normalizer import RunningNorm

FIXTURES = Path(__file__).parent / "fixtures" / "ckpt_v1"


# ------------------------------------------------------------------------------------- a new algorithm
@dataclass(frozen=True)
class ToyConfig(AgentCommon):
    """A deterministic actor on -Q of one scalar critic, bootstrapping from itself (no target networks)."""

    exploration_noise: float = 0.3
    log_std_min = -20.0  # not fields: the exported actor's unused log-std head is bounded like TQC's
    log_std_max = 2.0


class ToyState(struct.PyTreeNode):
    actor_params: Any
    critic_params: Any
    actor_opt: Any
    critic_opt: Any
    obs_norm: RunningNorm
    step: jax.Array


class ToyAgent(ActorCritic):
    METRICS = ("critic_loss", "actor_loss")

    def __init__(self, cfg, obs_size, action_size, axis_name=None):
        super().__init__(cfg, obs_size, action_size, n_critics=1, critic_outputs=1, axis_name=axis_name)

    def init(self, key, obs_norm=None):
        actor, critic = self.init_params(key)
        return ToyState(actor_params=actor, critic_params=critic, actor_opt=self.actor_tx.init(actor),
                        critic_opt=self.critic_tx.init(critic),
                        obs_norm=obs_norm if obs_norm is not None else RunningNorm.create(self.obs_size, enabled=False),
                        step=jnp.zeros((), jnp.int32))

    def mu(self, params, obs):
        return jnp.tanh(self.actor.apply(params, obs)[0])

    def act(self, state, obs, key=None, deterministic=False):
        a = self.mu(state.actor_params, state.obs_norm.normalize(obs))
        return a if deterministic else jnp.clip(a + self.cfg.exploration_noise * jax.random.normal(key, a.shape), -1, 1)

    def q_estimates(self, state, obs, action):
        return {"mean": scalar_q(self.critic, state.critic_params, state.obs_norm.normalize(obs), action)[:, 0]}

    def update(self, state, batch, key):
        obs, next_obs = state.obs_norm.normalize(batch.obs), state.obs_norm.normalize(batch.next_obs)
        next_q = scalar_q(self.critic, state.critic_params, next_obs, self.mu(state.actor_params, next_obs))[:, 0]
        y = jax.lax.stop_gradient(batch.reward + self.cfg.gamma * (1.0 - batch.terminated) * next_q)
        c_loss, c_grads = jax.value_and_grad(
            lambda p: jnp.mean((scalar_q(self.critic, p, obs, batch.action)[:, 0] - y) ** 2))(state.critic_params)
        a_loss, a_grads = jax.value_and_grad(
            lambda p: -jnp.mean(scalar_q(self.critic, state.critic_params, obs, self.mu(p, obs))))(state.actor_params)
        c_grads, a_grads = mean_over_devices((c_grads, a_grads), self.axis_name)
        critic, critic_opt = optimiser_step(self.critic_tx, c_grads, state.critic_opt, state.critic_params)
        actor, actor_opt = optimiser_step(self.actor_tx, a_grads, state.actor_opt, state.actor_params)
        new = state.replace(actor_params=actor, critic_params=critic, actor_opt=actor_opt, critic_opt=critic_opt,
                            step=state.step + 1)
        return new, mean_over_devices({"critic_loss": c_loss, "actor_loss": a_loss}, self.axis_name)


@pytest.fixture
def toy_registered():
    registry.register("toy", ToyConfig, ToyAgent)  # the one line that adds the algorithm
    yield
    registry.unregister("toy")


TINY = tiny.args("toy_point_goal", "--buffer.capacity", "400", "--loop.batch-size", "16", "--loop.steps-per-chunk", "10",
                 "--loop.learning-starts", "20", "--loop.grad-updates-per-step", "1", "--loop.eval-every", "40",
                 "--loop.num-eval-envs", "2", "--log.no-tensorboard", drop=tiny.TQC_FLAGS)


def test_a_registered_agent_trains_through_the_cli_and_resumes(toy_registered, tmp_path, capsys):
    d = tmp_path / "toy"
    assert train_main(TINY + ["--algo", "toy", "--agent.exploration-noise", "0.2", "--total-steps", "80",
                              "--run-dir", str(d)]) == 0
    stored = json.loads((d / "config.json").read_text())["train"]
    assert stored["algo"] == "toy" and stored["agent"]["exploration_noise"] == 0.2
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert summary["algo"] == "toy" and summary["env_steps"] == 80
    assert "eval_success" in summary["final"]
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["updates"] > 0 and np.isfinite(rows[-1]["critic_loss"]) and np.isfinite(rows[-1]["actor_loss"])
    assert (d / "policy" / "actor.npz").is_file()  # the toy's actor is a TanhGaussianActor: it exports
    # The checkpoint records the algorithm, and the run resumes from it with the toy agent.
    assert train_main(["--resume", str(d), "--total-steps", "120", "--log.no-progress-bar"]) == 0
    assert json.loads((d / "summary.json").read_text())["summary"]["env_steps"] == 120
    with pytest.raises(CheckpointError, match="is of a toy agent, this run's agent is tqc"):
        Checkpointer(d / "checkpoints", algo="tqc").restore({"buffer": None})
    capsys.readouterr()


def test_the_cli_choices_are_the_registry(toy_registered, capsys):
    from typing import get_args

    algo = {f.name: f for f in dataclasses.fields(train_args_type(ToyConfig))}["algo"]
    assert get_args(get_args(algo.type)[0]) == ("tqc", "sac", "td3", "ddpg", "toy")
    with pytest.raises(SystemExit):
        train_main(["--algo", "toy", "--help"])
    assert "{tqc,sac,td3,ddpg,toy}" in capsys.readouterr().out
    registry.unregister("toy")
    assert train_main(["--algo", "toy"]) == 2
    assert capsys.readouterr().err.strip() == "error: --algo 'toy' is not one of tqc, sac, td3, ddpg"


def test_config_validation_reads_the_registry(toy_registered):
    cfg = TrainConfig(env="toy_point_goal", algo="toy", agent=ToyConfig())
    assert from_dict(dataclasses.asdict(cfg)) == cfg
    assert agent_config_for("toy", TQCConfig(actor_hidden=(7,), gamma=0.9)) == ToyConfig(actor_hidden=(7,), gamma=0.9)
    with pytest.raises(ConfigError, match="algo='toy' needs a ToyConfig"):
        TrainConfig(algo="toy", agent=TQCConfig())
    with pytest.raises(ConfigError, match="TrainConfig.algo must be one of tqc, sac, td3, ddpg, toy, got 'ppo'"):
        TrainConfig(algo="ppo")


def test_builtin_registry_and_protocol():
    assert registry.names()[:4] == ("tqc", "sac", "td3", "ddpg")
    cfgs = {"tqc": TQCConfig, "sac": SACConfig, "td3": TD3Config, "ddpg": DDPGConfig}
    small = dict(actor_hidden=(8,), critic_hidden=(8,))
    b = Batch(obs=jnp.ones((4, 3)), action=jnp.zeros((4, 2)), reward=jnp.ones((4,)), terminated=jnp.zeros((4,)),
              next_obs=jnp.ones((4, 3)))
    for name, cfg_cls in cfgs.items():
        assert registry.config_class(name) is cfg_cls
        agent = registry.agent_class(name)(cfg_cls(**small), 3, 2)
        assert isinstance(agent, Agent), name
        state = agent.init(jax.random.PRNGKey(0))
        assert int(state.step) == 0 and state.obs_norm.mean.shape == (3,) and "actor_params" in dir(state)
        shapes = agent.metric_shapes()
        _, metrics = jax.eval_shape(agent.update, state, b, jax.random.PRNGKey(1))
        assert {k: (v.shape, v.dtype) for k, v in metrics.items()} == {k: (s.shape, s.dtype) for k, s in shapes.items()}
        assert agent.act(state, jnp.ones((5, 3)), jax.random.PRNGKey(2)).shape == (5, 2)
        assert agent.q_estimates(state, jnp.ones((5, 3)), jnp.zeros((5, 2)))["mean"].shape == (5,)
    with pytest.raises(registry.UnknownAlgoError, match="unknown algo 'ppo'; valid: tqc, sac, td3, ddpg"):
        registry.agent_class("ppo")
    with pytest.raises(ValueError, match="lower-case identifier"):
        registry.register("My Algo", ToyConfig, ToyAgent)


def test_registry_and_config_import_without_jax():
    import subprocess

    script = Path(__file__).parent / "scripts" / "registry_without_jax.py"
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "('tqc', 'sac', 'td3', 'ddpg')"


# ------------------------------------------------------------------ a network factory of its own
class LinearActor(nn.Module):
    """A one-layer actor: tanh(W s + b), an actor the NumPy policy loader does not run."""

    action_size: int

    @nn.compact
    def __call__(self, obs):
        return jnp.tanh(nn.Dense(self.action_size)(obs))


class LinearNetworks(NamedTuple):
    actor: nn.Module
    critic: nn.Module

    def inference(self, actor_params, obs):
        return self.actor.apply(actor_params, obs)

    def export_actor(self, actor_params):
        return ActorExport(actor_params, {"kind": "toy_linear"})


def linear_networks(cfg, action_size, n_critics, critic_outputs):
    return LinearNetworks(LinearActor(action_size),
                          make_critic_ensemble(n_critics, critic_outputs, tuple(cfg.critic_hidden), cfg.activation))


class LinearToyAgent(ToyAgent):
    """The toy agent on networks of its own factory: only the factory and the deterministic action change."""

    network_factory = staticmethod(linear_networks)

    def mu(self, params, obs):
        return self.networks.inference(params, obs)


def test_an_agent_names_its_network_factory_and_its_actor_exports(tmp_path):
    """The policy export writes what the factory declares; the NumPy loader refuses a kind it cannot run in one
    line, and the exported params run with the factory's inference function give the agent's actions."""
    from tqc_jax.run.policy import PolicyError, export_policy, load_policy, read_actor_params
    from tqc_jax.training.loop import Loop
    from toy_envs import PointGoalEnv

    env = PointGoalEnv()
    cfg = TrainConfig(env=env.name, algo="ddpg", agent=DDPGConfig(actor_hidden=(8,), critic_hidden=(8,)))
    loop = Loop(cfg, env=env, agent_factory=LinearToyAgent)
    assert isinstance(loop.agent.actor, LinearActor) and loop.agent.networks.critic is loop.agent.critic
    state = loop.agent.init(jax.random.PRNGKey(0))
    state = state.replace(actor_params=jax.tree_util.tree_map(lambda x: 3.0 * x, state.actor_params))
    path = export_policy(loop, state, tmp_path / "policy")
    stored = json.loads((path / "config.json").read_text())
    assert stored["actor"] == {"kind": "toy_linear"}
    with pytest.raises(PolicyError) as e:
        load_policy(path)
    assert str(e.value) == (f"{path / 'config.json'}: the NumPy loader runs actors of kind tanh_gaussian_mlp, this "
                            "export's is 'toy_linear': read its params with read_actor_params(path) and run them with "
                            "its network factory's inference function")
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(6, loop.obs_size)), jnp.float32)
    got = loop.agent.networks.inference(read_actor_params(path), state.obs_norm.normalize(obs))
    np.testing.assert_array_equal(np.asarray(got), np.asarray(loop.agent.act(state, obs, deterministic=True)))
    assert float(jnp.max(jnp.abs(got))) > 0.1  # not a trivial policy
    # The built-in factory's export still loads in NumPy (its entry names no kind).
    builtin = Loop(cfg, env=env)
    assert "kind" not in json.loads((export_policy(builtin, builtin.agent.init(jax.random.PRNGKey(0)),
                                                   tmp_path / "builtin") / "config.json").read_text())["actor"]
    assert load_policy(tmp_path / "builtin").action_size == loop.action_size


# ------------------------------------------------------------------------------- old checkpoints
@pytest.mark.parametrize("algo", ["tqc", "td3"])
def test_checkpoints_of_the_code_before_agents_restore_and_resume(algo, tmp_path):
    """tests/fixtures/ckpt_v1/<algo> was written by commit 7236418, before tqc_jax/agents/ (its state classes lived
    in tqc_jax/tqc.py and tqc_jax/baselines.py, both gone; format 1 with the tree structure as a string)."""
    from tqc_jax.training.programs import Trainer

    run = tmp_path / algo
    shutil.copytree(FIXTURES / algo, run)
    expected = json.loads((run / "expected.json").read_text())
    cfg = from_dict(json.loads((run / "config.json").read_text())["train"])
    trainer = Trainer(cfg)
    with Checkpointer(run / "checkpoints", algo=algo) as ck:
        carry, meta = ck.restore(trainer.restore_template())  # every leaf's CRC-32 is checked on the way
    assert trainer.env_steps(carry) == expected["env_steps"] and int(carry.agent.step) == expected["agent_step"]
    action = trainer.loop.agent.act(carry.agent, jnp.asarray(expected["probe_obs"], jnp.float32), deterministic=True)
    # Same params and inputs; the tolerance only covers another processor's float rounding in a 3-8-2 MLP.
    np.testing.assert_allclose(np.asarray(action), expected["probe_action"], rtol=1e-5, atol=1e-6)
    # A state class of another name with the same fields restores too (a comparison of the printed tree
    # structure would refuse it: that names the class).
    renamed = type("RenamedState", (type(carry.agent),), {"__module__": __name__})
    template = trainer.restore_template()
    template = template.replace(agent=renamed(**{f.name: getattr(template.agent, f.name)
                                                 for f in dataclasses.fields(template.agent)}))
    with Checkpointer(run / "checkpoints") as ck:
        again, _ = ck.restore(template)
    assert type(again.agent).__name__ == "RenamedState"
    # And the run continues from it through the CLI.
    assert train_main(["--resume", str(run), "--total-steps", "60", "--log.no-progress-bar"]) == 0
    assert json.loads((run / "summary.json").read_text())["summary"]["env_steps"] == 60
    with Checkpointer(run / "checkpoints") as ck:
        manifest = ck.read_manifest(60)
        assert ck.read_manifest(40)["format"] == 1  # the fixture's own checkpoint is kept (keep=3)
    assert manifest["format"] == 2 and manifest["algo"] == algo
    assert manifest["agent_static"] == {"obs_norm/clip": 5.0, "obs_norm/eps": 0.01, "obs_norm/enabled": False}


# ------------------------------------------------------------------------------------ TD3's actor step
def test_td3_actor_step_reads_the_critic_updated_in_the_same_step():
    """Fujimoto et al.'s TD3.py steps the critic, then computes the actor loss -Q_1(s, mu(s)) with it.
    Checked by recomputing the actor step by hand from the state before and the critic after the step."""
    from tqc_jax.agents.td3 import TD3

    cfg = TD3Config(actor_hidden=(16,), critic_hidden=(16,), policy_delay=1, critic_lr=3e-2, actor_lr=1e-2)
    agent = TD3(cfg, 3, 2)
    update = jax.jit(agent.update)
    state = agent.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)

    def batch():
        return Batch(obs=jnp.asarray(rng.normal(size=(32, 3)), jnp.float32),
                     action=jnp.asarray(rng.uniform(-1, 1, (32, 2)), jnp.float32),
                     reward=jnp.asarray(rng.normal(size=32), jnp.float32), terminated=jnp.zeros(32),
                     next_obs=jnp.asarray(rng.normal(size=(32, 3)), jnp.float32))

    for i in range(3):  # Adam moments away from their first-step sign(g) regime
        state, _ = update(state, batch(), jax.random.PRNGKey(10 + i))
    b = batch()
    new, _ = update(state, b, jax.random.PRNGKey(20))

    def actor_step_with(critic_params):
        def loss(p):
            a = jnp.tanh(agent.actor.apply(p, b.obs)[0])
            q1 = agent.critic.apply(critic_params, b.obs, a)[0, :, 0]  # critic 0 of the ensemble
            return -jnp.mean(q1)

        updates, _ = optax.adam(cfg.actor_lr).update(jax.grad(loss)(state.actor_params), state.actor_opt,
                                                     state.actor_params)
        return optax.apply_updates(state.actor_params, updates)

    leaves = jax.tree_util.tree_leaves
    fresh, stale = actor_step_with(new.critic_params), actor_step_with(state.critic_params)
    for got, want in zip(leaves(new.actor_params), leaves(fresh)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    # The check tells the two apart: the stale critic's step is far outside that tolerance.
    assert max(float(np.max(np.abs(x - y))) for x, y in zip(leaves(fresh), leaves(stale))) > 1e-4
