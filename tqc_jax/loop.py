"""The training loop, once: a step factory whose pure functions every compile mode and the host driver use.

`Loop(cfg, env, agent)` holds the static parts of one training run (the env, the vector env of this
device's share of the envs, the eval env, the agent, the replay buffer plan, the batch size per sampling
call) and exposes pure, jittable functions of the carry:

* `init(key) -> TrainCarry`: agent, vector env, empty replay buffer, loop key, step counter;
* `chunk(carry) -> (carry, metrics)`: K iterations inside one `lax.scan`. One iteration = one vector env
  step (uniform random actions for the first `learning_starts` env steps, the stochastic policy
  afterwards) + one insert into the replay buffer + G gradient updates on batches sampled once as (G, B);
* `evaluate(agent_state, key) -> metrics`: deterministic episodes on separate eval envs;
* `act` / `learn` / `summarize`: the pieces of an iteration, for the host-env path (`tqc_jax.host_loop`),
  which steps a Gymnasium env on the host between them.

`axis_name` is the data-parallel mesh axis (None on one device): the agent averages its gradients over it,
the normaliser merges its statistics over it, and `chunk` gathers the per-env episode outputs over it
before summarising. How these functions are compiled (one run, vmapped seeds, sharded devices, both) is
`tqc_jax.programs`; the host loop between chunks is `tqc_jax.driver`.
"""

from __future__ import annotations

import math
from typing import Dict, Optional

import jax
import jax.numpy as jnp
from flax import struct

import envs as envs_lib
from envs import TimeLimit, VectorEnv, VecState
from tqc_jax import buffer as rb
from tqc_jax import her
from tqc_jax.agents import registry
from tqc_jax.agents.common import Batch
from tqc_jax.config import TrainConfig
from tqc_jax.evaluation import rollout_episodes
from tqc_jax.normalizer import RunningNorm
from tqc_jax.obs import flat_obs, flat_size

# The evaluation key of the run with integer seed s at env step t is fold_in(PRNGKey(s + EVAL_KEY_OFFSET), t)
# (the host-env path seeds its Gymnasium eval envs with s + EVAL_KEY_OFFSET + t).
EVAL_KEY_OFFSET = 1_000_003
# Metric names the host side relies on.
EVAL_RETURN = "eval_return"
EVAL_SUCCESS = "eval_success"
# Per-step outputs of `learn` laid out (num_envs,): gathered over the data-parallel axis before summarising.
ENV_OUTPUTS = ("done", "episode_return", "episode_length", "is_success", "reward")


def planned_env_steps(cfg: TrainConfig) -> int:
    """The env steps a run of `cfg` takes: `total_steps` rounded up to whole chunks (per seed)."""
    loop = cfg.loop
    chunks = math.ceil(math.ceil(loop.total_steps / loop.num_envs) / loop.steps_per_chunk)
    return chunks * loop.steps_per_chunk * loop.num_envs


def main_metric(goal_env: bool) -> str:
    """The evaluation metric that says whether a task is solved: success for goal envs, else return."""
    return EVAL_SUCCESS if goal_env else EVAL_RETURN


def eval_key(seed: int, step: int) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed + EVAL_KEY_OFFSET), step)


class TrainCarry(struct.PyTreeNode):
    agent: object
    env: VecState
    buffer: rb.BufferState
    key: jax.Array
    vec_step: jax.Array  # () int32, vector env steps taken


def masked_mean(x, mask):
    n = jnp.sum(mask)
    return jnp.where(n > 0, jnp.sum(x * mask) / jnp.maximum(n, 1), jnp.nan)


def make_agent(cfg: TrainConfig, obs_size: int, action_size: int, axis_name: Optional[str] = None):
    """The agent of `cfg.algo` (its `tqc_jax.agents.registry` entry) for these input sizes."""
    return registry.agent_class(cfg.algo)(cfg.agent, obs_size, action_size, axis_name=axis_name)


class Loop:
    """The static parts and pure functions of one training run; see the module docstring.

    `num_shards` > 1: this is one device's share of a data-parallel run (`num_envs / num_shards` envs, that
    share of every batch and of the buffer; `axis_name` names the mesh axis). `agent_factory(cfg.agent,
    obs_size, action_size, axis_name=...)` replaces the agent of `cfg.algo`."""

    def __init__(self, cfg: TrainConfig, env: Optional[envs_lib.Env] = None, agent_factory=None,
                 axis_name: Optional[str] = None, num_shards: int = 1):
        self.cfg = cfg
        loop = cfg.loop
        self.axis_name = axis_name
        self.num_shards = int(num_shards)
        self.env = env if env is not None else envs_lib.make(cfg.env)
        self.num_envs = loop.num_envs // self.num_shards  # this shard's envs
        self.batch_size = loop.batch_size // self.num_shards  # per sampling call, this shard's share
        self.vec_env = VectorEnv(self.env, self.num_envs, cfg.episode_length)
        self.eval_env = TimeLimit(self.env, cfg.episode_length)
        self.episode_length = self.eval_env.episode_length
        self.action_size = int(self.env.action_size)
        self.goal_env = bool(self.env.is_goal_env)
        self.use_her = self.goal_env and cfg.her.strategy != "none" and cfg.her.n_sampled_goal > 0
        self.obs_example = jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs
        self.obs_size = flat_size(self.obs_example)
        if agent_factory is None:
            self.agent = make_agent(cfg, self.obs_size, self.action_size, axis_name)
        else:
            self.agent = agent_factory(cfg.agent, self.obs_size, self.action_size, axis_name=axis_name)
        # The whole run's buffer (all envs), and this shard's slice of it (the same rows over its envs).
        self.global_plan = rb.plan(cfg.buffer.capacity, loop.num_envs, self.obs_example, self.action_size)
        self.plan = (self.global_plan if self.num_shards == 1 else
                     rb.plan(self.global_plan.rows * self.num_envs, self.num_envs, self.obs_example, self.action_size))
        self.learning_starts_vec = math.ceil(loop.learning_starts / loop.num_envs)
        self.env_steps_per_chunk = loop.steps_per_chunk * loop.num_envs
        self.total_env_steps = planned_env_steps(cfg)
        self.num_chunks = self.total_env_steps // self.env_steps_per_chunk

    @property
    def main_metric(self) -> str:
        return main_metric(self.goal_env)

    # ------------------------------------------------------------------------------------ init
    def init_norm(self) -> RunningNorm:
        ncfg = self.cfg.normalizer
        return RunningNorm.create(self.obs_size, ncfg.clip, ncfg.eps, ncfg.enabled)

    def init_agent(self, key: jax.Array):
        return self.agent.init(key, self.init_norm())

    def init_buffer(self) -> rb.BufferState:
        return rb.init(self.plan, self.obs_example, self.action_size)

    def split_init_key(self, key: jax.Array):
        """(loop key, agent key, env key) of a run's init key: the one split every mode uses."""
        return jax.random.split(key, 3)

    def init(self, key: jax.Array) -> TrainCarry:
        """The carry of a run started from `key` (pure; vmappable). PRNGKey(s) gives the run with seed s."""
        key, k_agent, k_env = self.split_init_key(key)
        return TrainCarry(agent=self.init_agent(k_agent), env=self.vec_env.reset(k_env), buffer=self.init_buffer(),
                          key=key, vec_step=jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------------------- sampling
    def sample_batches(self, buffer: rb.BufferState, key: jax.Array, n_batches: int):
        """n_batches x batch_size transitions, HER-relabeled for goal envs, as flat network inputs."""
        b = self.batch_size
        k_idx, k_her = jax.random.split(key)
        if self.use_her and self.cfg.her.episodes == "finished":
            t, e = rb.sample_finished_indices(buffer, k_idx, n_batches * b)
        else:
            t, e = rb.sample_indices(buffer, k_idx, n_batches * b)
        data = rb.gather(buffer, t, e)
        if self.use_her:
            # Relabel per batch so every batch holds the exact k/(k+1) fraction.
            t2, e2 = t.reshape(n_batches, b), e.reshape(n_batches, b)
            data2 = jax.tree_util.tree_map(lambda x: x.reshape((n_batches, b) + x.shape[1:]), data)
            keys = jax.random.split(k_her, n_batches)
            data2 = jax.vmap(lambda d, tt, ee, k: her.relabel(buffer, d, tt, ee, k, self.cfg.her, self.env)[0])(
                data2, t2, e2, keys
            )
            data = jax.tree_util.tree_map(lambda x: x.reshape((n_batches * b,) + x.shape[2:]), data2)
        batch = Batch(
            obs=flat_obs(data["obs"]),
            action=data["action"],
            reward=data["reward"],
            terminated=data["terminated"],
            next_obs=flat_obs(data["next_obs"]),
        )
        return jax.tree_util.tree_map(lambda x: x.reshape((n_batches, b) + x.shape[1:]), batch)

    # ---------------------------------------------------------------------------------- chunk
    def act(self, carry: TrainCarry, obs, key: jax.Array) -> jax.Array:
        """Uniform random actions during warm-up, the stochastic policy afterwards. obs: flat (num_envs, D)."""
        k_rand, k_pi = jax.random.split(key)
        random_action = jax.random.uniform(k_rand, (obs.shape[0], self.action_size), minval=-1.0, maxval=1.0)
        policy_action = self.agent.act(carry.agent, obs, k_pi)
        return jnp.where(carry.vec_step < self.learning_starts_vec, random_action, policy_action)

    def learn(self, carry: TrainCarry, tr, key: jax.Array) -> tuple[TrainCarry, dict]:
        """Insert one vector step's transitions, update the normaliser, then G gradient updates (after warm-up).

        `tr` is an `envs.Transition` (or anything with its fields). Returns the carry with the agent, buffer
        and step advanced (env and key untouched) and the per-step outputs `summarize` reduces."""
        loop = self.cfg.loop
        k_sample, k_update = jax.random.split(key)
        buffer = rb.add(
            carry.buffer,
            {"obs": tr.obs, "action": tr.action, "reward": tr.reward, "terminated": tr.terminated,
             "truncated": tr.truncated, "next_obs": tr.next_obs},
            tr.done,
        )
        agent = carry.agent.replace(obs_norm=carry.agent.obs_norm.update(flat_obs(tr.obs), self.axis_name))

        def do_update(a):
            batches = self.sample_batches(buffer, k_sample, loop.grad_updates_per_step)
            return self.agent.update_many(a, batches, k_update)

        def skip(a):
            zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), self.agent.metric_shapes())
            return a, zeros

        updating = carry.vec_step + 1 >= self.learning_starts_vec
        agent, metrics = jax.lax.cond(updating, do_update, skip, agent)
        out = {
            "updated": updating.astype(jnp.float32),
            "metrics": metrics,
            "done": tr.done,
            "episode_return": tr.episode_return,
            "episode_length": jnp.asarray(tr.episode_length, jnp.float32),
            "is_success": tr.is_success,
            "reward": tr.reward,
        }
        return carry.replace(agent=agent, buffer=buffer, vec_step=carry.vec_step + 1), out

    def iteration(self, carry: TrainCarry, _=None):
        key, k_act, k_learn = jax.random.split(carry.key, 3)
        action = self.act(carry, flat_obs(carry.env.env.obs), k_act)
        env_state, tr = self.vec_env.step(carry.env, action)
        carry, out = self.learn(carry, tr, k_learn)
        return carry.replace(env=env_state, key=key), out

    def chunk(self, carry: TrainCarry):
        """`steps_per_chunk` iterations in one `lax.scan`; returns the carry and the chunk's metrics."""
        carry, out = jax.lax.scan(self.iteration, carry, None, length=self.cfg.loop.steps_per_chunk)
        if self.axis_name is not None:  # (steps, this shard's envs) -> (steps, all envs), in global env order
            out = dict(out)
            for k in ENV_OUTPUTS:
                out[k] = jax.lax.all_gather(out[k], self.axis_name, axis=1, tiled=True)
        return carry, self.summarize(out)

    def summarize(self, out: dict) -> Dict[str, jax.Array]:
        """Chunk metrics from the stacked per-step outputs of `learn`."""
        upd = out["updated"]
        metrics = {k: masked_mean(v, upd) for k, v in out["metrics"].items()}
        done = out["done"]
        metrics.update(
            train_episodes=jnp.sum(done),
            train_return=masked_mean(out["episode_return"], done),
            train_length=masked_mean(out["episode_length"], done),
            train_reward=jnp.mean(out["reward"]),
            updates=jnp.sum(upd) * self.cfg.loop.grad_updates_per_step,
        )
        if self.goal_env:
            metrics["train_success"] = masked_mean(out["is_success"], done)
        return metrics

    # ------------------------------------------------------------------------------------ eval
    def evaluate(self, agent_state, key: jax.Array) -> Dict[str, jax.Array]:
        """`num_eval_envs` deterministic episodes from `key`: mean/std return, mean length (and success)."""
        ep = rollout_episodes(self.eval_env, lambda o: self.agent.act(agent_state, o, deterministic=True), key,
                              self.cfg.loop.num_eval_envs)
        out = {EVAL_RETURN: jnp.mean(ep["return"]), "eval_return_std": jnp.std(ep["return"]),
               "eval_length": jnp.mean(ep["length"])}
        if self.goal_env:
            out[EVAL_SUCCESS] = jnp.mean(ep["success"])
        return out
