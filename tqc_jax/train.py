"""The on-device training loop.

One iteration = one vector env step (uniform random actions for the first `learning_starts` env
steps, the stochastic policy afterwards) + one insert into the replay buffer + G gradient updates on
batches sampled once as (G, B). K iterations run inside one jitted `lax.scan` whose carry is donated;
the host loop runs between chunks only: deterministic evaluation on separate eval envs, the
`progress_fn(step, metrics)` callback, and whatever hooks the caller passes (checkpoints, logging).
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, Optional

import jax
import jax.numpy as jnp
from flax import struct

import envs as envs_lib
from envs import TimeLimit, VectorEnv, VecState
from tqc_jax import buffer as rb
from tqc_jax import her
from tqc_jax.config import TrainConfig
from tqc_jax.evaluation import rollout_episodes
from tqc_jax.normalizer import RunningNorm
from tqc_jax.obs import flat_obs, flat_size
from tqc_jax.tqc import Batch, TQCState


class TrainCarry(struct.PyTreeNode):
    agent: TQCState
    env: VecState
    buffer: rb.BufferState
    key: jax.Array
    vec_step: jax.Array  # () int32, vector env steps taken


class NonFiniteError(FloatingPointError):
    """A loss or parameter became NaN/Inf. The message names the step and the metric."""


ProgressFn = Callable[[int, Dict[str, float]], None]


def _masked_mean(x, mask):
    n = jnp.sum(mask)
    return jnp.where(n > 0, jnp.sum(x * mask) / jnp.maximum(n, 1), jnp.nan)


class Trainer:
    """Builds the jitted chunk and eval functions for one `TrainConfig`. Holds no mutable state."""

    def __init__(self, cfg: TrainConfig, env: Optional[envs_lib.Env] = None, agent_factory=None):
        self.cfg = cfg
        loop = cfg.loop
        self.env = env if env is not None else envs_lib.make(cfg.env)
        self.vec_env = VectorEnv(self.env, loop.num_envs, cfg.episode_length)
        self.eval_env = TimeLimit(self.env, cfg.episode_length)
        self.episode_length = self.eval_env.episode_length
        self.action_size = int(self.env.action_size)
        self.goal_env = bool(self.env.is_goal_env)
        self.use_her = self.goal_env and cfg.her.strategy != "none" and cfg.her.n_sampled_goal > 0
        self.obs_example = jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs
        self.obs_size = flat_size(self.obs_example)
        if agent_factory is None:
            from tqc_jax.baselines import agent_class

            agent_factory = agent_class(cfg.algo)
        self.agent = agent_factory(cfg.agent, self.obs_size, self.action_size)
        self.batch_size = loop.batch_size  # per sampling call; a data-parallel trainer samples its share per device
        self.axis_name: Optional[str] = None  # the data-parallel mesh axis (tqc_jax/parallel.py); None: one device
        self.plan = rb.plan(cfg.buffer.capacity, loop.num_envs, self.obs_example, self.action_size)
        self.learning_starts_vec = math.ceil(loop.learning_starts / loop.num_envs)
        self.env_steps_per_chunk = loop.steps_per_chunk * loop.num_envs
        total_vec = math.ceil(loop.total_steps / loop.num_envs)
        self.num_chunks = math.ceil(total_vec / loop.steps_per_chunk)
        self.total_env_steps = self.num_chunks * self.env_steps_per_chunk
        self.chunk = jax.jit(self._chunk, donate_argnums=0)
        self.evaluate = jax.jit(self._evaluate)

    # ------------------------------------------------------------------------------------ init
    def init(self, seed: Optional[int] = None, check_memory: bool = False) -> TrainCarry:
        seed = self.cfg.loop.seed if seed is None else seed
        if check_memory:
            rb.check_fits(self.plan, self.cfg.buffer.max_memory_fraction)
        key = jax.random.PRNGKey(seed)
        key, k_agent, k_env = jax.random.split(key, 3)
        ncfg = self.cfg.normalizer
        norm = RunningNorm.create(self.obs_size, ncfg.clip, ncfg.eps, ncfg.enabled)
        return TrainCarry(
            agent=self.agent.init(k_agent, norm),
            env=jax.jit(self.vec_env.reset)(k_env),
            buffer=jax.jit(lambda: rb.init(self.plan, self.obs_example, self.action_size))(),
            key=key,
            vec_step=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------------------- sampling
    def sample_batches(self, buffer: rb.BufferState, key: jax.Array, n_batches: int) -> Batch:
        """n_batches x batch_size transitions, HER-relabeled for goal envs, as flat network inputs."""
        b = self.batch_size
        k_idx, k_her = jax.random.split(key)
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
    def _act(self, carry: TrainCarry, obs, key: jax.Array) -> jax.Array:
        """Uniform random actions during warm-up, the stochastic policy afterwards. obs: flat (num_envs, D)."""
        k_rand, k_pi = jax.random.split(key)
        random_action = jax.random.uniform(k_rand, (obs.shape[0], self.action_size), minval=-1.0, maxval=1.0)
        policy_action = self.agent.act(carry.agent, obs, k_pi)
        return jnp.where(carry.vec_step < self.learning_starts_vec, random_action, policy_action)

    def _learn(self, carry: TrainCarry, tr, key: jax.Array) -> tuple[TrainCarry, dict]:
        """Insert one vector step's transitions, update the normaliser, then G gradient updates (after warm-up).

        `tr` is an `envs.Transition` (or anything with its fields). Returns the carry with the agent, buffer
        and step advanced (env and key untouched) and the per-step outputs the chunk summarises."""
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
            zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), self._metric_shapes())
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

    def _iteration(self, carry: TrainCarry, _):
        key, k_act, k_learn = jax.random.split(carry.key, 3)
        action = self._act(carry, flat_obs(carry.env.env.obs), k_act)
        env_state, tr = self.vec_env.step(carry.env, action)
        carry, out = self._learn(carry, tr, k_learn)
        return carry.replace(env=env_state, key=key), out

    def _metric_shapes(self):
        return self.agent.metric_shapes()

    def _chunk(self, carry: TrainCarry):
        carry, out = jax.lax.scan(self._iteration, carry, None, length=self.cfg.loop.steps_per_chunk)
        return carry, self.summarize(out)

    def summarize(self, out: dict) -> Dict[str, jax.Array]:
        """Chunk metrics from the stacked per-step outputs of `_learn`."""
        upd = out["updated"]
        metrics = {k: _masked_mean(v, upd) for k, v in out["metrics"].items()}
        done = out["done"]
        metrics.update(
            train_episodes=jnp.sum(done),
            train_return=_masked_mean(out["episode_return"], done),
            train_length=_masked_mean(out["episode_length"], done),
            train_reward=jnp.mean(out["reward"]),
            updates=jnp.sum(upd) * self.cfg.loop.grad_updates_per_step,
        )
        if self.goal_env:
            metrics["train_success"] = _masked_mean(out["is_success"], done)
        return metrics

    # ------------------------------------------------------------------------------------ eval
    def _evaluate(self, agent: TQCState, key: jax.Array) -> Dict[str, jax.Array]:
        ep = rollout_episodes(self.eval_env, lambda o: self.agent.act(agent, o, deterministic=True), key,
                              self.cfg.loop.num_eval_envs)
        out = {"eval_return": jnp.mean(ep["return"]), "eval_return_std": jnp.std(ep["return"]),
               "eval_length": jnp.mean(ep["length"])}
        if self.goal_env:
            out["eval_success"] = jnp.mean(ep["success"])
        return out

    # ---------------------------------------------------------------------------------- host loop
    def env_steps(self, carry: TrainCarry) -> int:
        return int(carry.vec_step) * self.cfg.loop.num_envs

    def run(
        self,
        carry: Optional[TrainCarry] = None,
        progress_fn: Optional[ProgressFn] = None,
        on_chunk: Optional[Callable[[TrainCarry, int, Dict[str, float]], Any]] = None,
        eval_key: Optional[jax.Array] = None,
    ) -> tuple[TrainCarry, list]:
        """Runs chunks until `total_steps` (rounded up to whole chunks). Returns the carry and the metric
        history (one dict per chunk). `on_chunk(carry, step, metrics)` runs after each chunk, e.g. to
        checkpoint; returning True stops training."""
        loop = self.cfg.loop
        carry = self.init() if carry is None else carry
        eval_key = jax.random.PRNGKey(loop.seed + 1_000_003) if eval_key is None else eval_key
        history = []
        report = ChunkReport(self.agent.metric_shapes(), loop.eval_every, self.env_steps(carry), self.total_env_steps)
        while self.env_steps(carry) < self.total_env_steps:
            carry, metrics = self.chunk(carry)
            step = self.env_steps(carry)
            m = report.metrics(metrics, step)
            if report.eval_due(step):
                ev = jax.device_get(self.evaluate(carry.agent, jax.random.fold_in(eval_key, step)))
                m.update({k: float(v) for k, v in ev.items()})
            report.finish(m, step)
            history.append(m)
            if progress_fn is not None:
                progress_fn(step, m)
            if on_chunk is not None and on_chunk(carry, step, m):
                break
        return carry, history


class ChunkReport:
    """The host side of each chunk, shared by the device and host-env loops: metrics to floats (dropping the
    update metrics of warm-up chunks and the episode metrics of chunks where no episode ended), the
    non-finite guard, the evaluation schedule, and timing."""

    def __init__(self, metric_shapes: Dict[str, Any], eval_every: int, start_step: int, total_steps: int):
        self.update_keys = set(metric_shapes)
        self.every = eval_every
        self.total = total_steps
        self.start = start_step
        self.next_eval = (start_step // eval_every + 1) * eval_every if eval_every else None
        self.t0 = time.perf_counter()

    def metrics(self, device_metrics, step: int) -> Dict[str, float]:
        m = {k: float(v) for k, v in jax.device_get(device_metrics).items()}
        if m["updates"] == 0:  # still warming up: no update metrics to report
            m = {k: v for k, v in m.items() if k not in self.update_keys}
        if m["train_episodes"] == 0:
            m = {k: v for k, v in m.items() if not (k.startswith("train_") and k not in ("train_episodes", "train_reward"))}
        check_finite(m, step)
        return m

    def eval_due(self, step: int) -> bool:
        due = step >= self.total or (self.next_eval is not None and step >= self.next_eval)
        while self.next_eval is not None and self.next_eval <= step:
            self.next_eval += self.every
        return due

    def finish(self, m: Dict[str, float], step: int) -> None:
        elapsed = time.perf_counter() - self.t0
        m.update(env_steps=step, wall_time=elapsed, sps=(step - self.start) / max(elapsed, 1e-9))


_GUARDED = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean", "target_mean")


def check_finite(metrics: Dict[str, float], step: int) -> None:
    for k in _GUARDED:
        if k in metrics and not math.isfinite(metrics[k]):
            raise NonFiniteError(f"non-finite {k} = {metrics[k]} in the chunk ending at env step {step}")


def train(cfg: TrainConfig, progress_fn: Optional[ProgressFn] = None, env=None):
    """Convenience: build a `Trainer`, run it, return (trainer, carry, history)."""
    trainer = Trainer(cfg, env=env)
    carry, history = trainer.run(progress_fn=progress_fn)
    return trainer, carry, history
