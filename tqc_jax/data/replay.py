"""The replay buffer as one value: a frozen bundle of pure functions over its state (as flashbax's
`make_flat_buffer`), which the loop takes whole and calls without knowing the sampling rule.

    replay = make_her_buffer(plan, obs_example, action_size, batch_size, her=cfg.her, env=env)
    state = replay.init()
    state = replay.add(state, transition, done)          # one vector step, written in place at the ring index
    batches = replay.sample(state, key, n_batches)        # a `Batch` of (n_batches, batch_size, ...) network inputs

`make_her_buffer` is the ring buffer of `buffer` sampled uniformly (or over finished episodes only), with
hindsight relabelling (`her`) for goal envs; `make_nstep_buffer` the same buffer sampled as n-step transitions
(`nstep`, the batch's `discount` gamma**k); `make_replay(cfg, ...)` picks the bundle a `TrainConfig` asks for
(`buffer.n_step`). Another sampling rule (prioritised, ...) is another bundle of the same fields. Every bundle here keeps its
data in a `buffer.BufferState`, so checkpoints, the data-parallel layout (`specs`) and the memory plan are
the same for all of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import jax

from tqc_jax.agents.common import Batch
from tqc_jax.config import ConfigError, HerConfig, TrainConfig
from tqc_jax.core.obs import flat_obs
from tqc_jax.data import buffer as rb
from tqc_jax.data import her as her_lib
from tqc_jax.data import nstep


@dataclass(frozen=True)
class ReplayBuffer:
    """A replay buffer's pure functions (jittable; the state is a `buffer.BufferState` pytree)."""

    plan: rb.BufferPlan
    """The sizes of the state `init` allocates (rows x envs, bytes), known before anything is allocated."""
    init: Callable[[], rb.BufferState]
    """() -> an empty state."""
    add: Callable[[rb.BufferState, dict, jax.Array], rb.BufferState]
    """(state, transition, done) -> state: one vector step (leaves (num_envs, ...): `buffer.FIELDS`) written at
    the ring index; done = terminated | truncated."""
    sample: Callable[[rb.BufferState, jax.Array, int], Batch]
    """(state, key, n_batches) -> `Batch` of (n_batches, batch_size, ...) flat network inputs; n_batches is
    static."""
    end_episodes: Callable[[rb.BufferState], rb.BufferState]
    """state -> state with every env's open episode ended at its newest entry (`buffer.end_open_episodes`):
    for a run that cannot continue those episodes (a resumed host-env run)."""

    @staticmethod
    def specs(per_entry, per_env, whole):
        """A pytree prefix of the state that gives every leaf one of three values by its layout: `per_entry`
        for the [rows, num_envs, ...] leaves, `per_env` for the [num_envs] ones, `whole` for the counter (e.g.
        the PartitionSpecs that shard the env axis)."""
        return rb.BufferState(data=per_entry, episode_id=per_entry, episode_start=per_entry, episode_end=per_entry,
                              current_episode=per_env, current_start=per_env, insert_count=whole)


def to_batch(data: dict, n_batches: int, batch_size: int) -> Batch:
    """Gathered transitions (leading axis n_batches * batch_size, structured observations; `discount` where
    they have one) as a `Batch` of flat network inputs laid out (n_batches, batch_size, ...)."""
    batch = Batch(obs=flat_obs(data["obs"]), action=data["action"], reward=data["reward"],
                  terminated=data["terminated"], next_obs=flat_obs(data["next_obs"]), discount=data.get("discount"))
    return jax.tree_util.tree_map(lambda x: x.reshape((n_batches, batch_size) + x.shape[1:]), batch)


def relabel_per_batch(state: rb.BufferState, data: dict, t, e, key, n_batches: int, batch_size: int,
                      her: HerConfig, env) -> dict:
    """`her.relabel` applied to each of the n_batches batches of `data` (sampled at steps t, envs e) on its own,
    so every batch holds the exact k/(k+1) relabelled fraction."""
    lay = lambda x: x.reshape((n_batches, batch_size) + x.shape[1:])  # noqa: E731
    flat = lambda x: x.reshape((n_batches * batch_size,) + x.shape[2:])  # noqa: E731
    keys = jax.random.split(key, n_batches)
    out = jax.vmap(lambda d, tt, ee, k: her_lib.relabel(state, d, tt, ee, k, her, env)[0])(
        jax.tree_util.tree_map(lay, data), lay(t), lay(e), keys)
    return jax.tree_util.tree_map(flat, out)


def sample_steps(state: rb.BufferState, key, n: int, her: Optional[HerConfig]):
    """(t, e) of n entries: uniform over all stored ones, or over finished episodes' ones when `her` asks."""
    if her is not None and her.episodes == "finished":
        return rb.sample_finished_indices(state, key, n)
    return rb.sample_indices(state, key, n)


def make_her_buffer(plan: rb.BufferPlan, obs_example, action_size: int, batch_size: int,
                    her: Optional[HerConfig] = None, env=None) -> ReplayBuffer:
    """The ring buffer of `plan` for un-batched observations like `obs_example`, sampled `batch_size` entries
    per batch: uniform over its entries (`her` None), or with hindsight relabelling by `her` (its `episodes`
    rule, its strategy and k, rewards recomputed by `env.compute_reward`)."""
    if her is not None and env is None:
        raise ValueError("make_her_buffer: HER needs the env whose compute_reward relabels the rewards")

    def sample(state: rb.BufferState, key: jax.Array, n_batches: int) -> Batch:
        k_idx, k_her = jax.random.split(key)
        t, e = sample_steps(state, k_idx, n_batches * batch_size, her)
        data = rb.gather(state, t, e)
        if her is not None:
            data = relabel_per_batch(state, data, t, e, k_her, n_batches, batch_size, her, env)
        return to_batch(data, n_batches, batch_size)

    return ReplayBuffer(plan=plan, init=lambda: rb.init(plan, obs_example, action_size), add=rb.add,
                        sample=sample, end_episodes=rb.end_open_episodes)


def goals_per_batch(state: rb.BufferState, data: dict, t, e, key, n_batches: int, batch_size: int, her: HerConfig):
    """`her.hindsight_goals` of each of the n_batches batches on its own (the exact k/(k+1) fraction in every
    batch): (goal, mask) over all entries, goal None when nothing is relabelled."""
    lay = lambda x: x.reshape((n_batches, batch_size) + x.shape[1:])  # noqa: E731
    keys = jax.random.split(key, n_batches)
    goal, mask = jax.vmap(lambda d, tt, ee, k: her_lib.hindsight_goals(state, d, tt, ee, k, her))(
        jax.tree_util.tree_map(lay, data), lay(t), lay(e), keys)
    flat = lambda x: None if x is None else x.reshape((n_batches * batch_size,) + x.shape[2:])  # noqa: E731
    return flat(goal), flat(mask)


def make_nstep_buffer(plan: rb.BufferPlan, obs_example, action_size: int, batch_size: int, n_step: int,
                      gamma: float, her: Optional[HerConfig] = None, env=None) -> ReplayBuffer:
    """The ring buffer of `plan`, sampled as `n_step`-step transitions with discount `gamma` (`nstep`): each
    `Batch` carries its per-sample `discount` gamma**k. Entries are drawn as by `make_her_buffer`; with `her`,
    the relabelled ones have every step's reward recomputed by `env.compute_reward` for their goal."""
    if her is not None and env is None:
        raise ValueError("make_nstep_buffer: HER needs the env whose compute_reward relabels the rewards")

    def sample(state: rb.BufferState, key: jax.Array, n_batches: int) -> Batch:
        k_idx, k_her = jax.random.split(key)
        t, e = sample_steps(state, k_idx, n_batches * batch_size, her)
        data = rb.gather(state, t, e, fields=("obs", "action"))
        goal = mask = None
        if her is not None:
            goal, mask = goals_per_batch(state, data, t, e, k_her, n_batches, batch_size, her)
        data = nstep.nstep_transitions(state, data, t, e, n_step, gamma, goal, mask, env)
        return to_batch(data, n_batches, batch_size)

    return ReplayBuffer(plan=plan, init=lambda: rb.init(plan, obs_example, action_size), add=rb.add,
                        sample=sample, end_episodes=rb.end_open_episodes)


def uses_her(cfg: TrainConfig, env) -> bool:
    """Whether a run of `cfg` on `env` relabels: a goal env, a strategy, and k > 0."""
    return bool(env.is_goal_env) and cfg.her.strategy != "none" and cfg.her.n_sampled_goal > 0


def make_replay(cfg: TrainConfig, env, plan: rb.BufferPlan, obs_example, action_size: int,
                batch_size: int) -> ReplayBuffer:
    """The replay bundle `cfg` asks for, on `plan` (one device's share), sampling `batch_size` per batch:
    `make_her_buffer`, or `make_nstep_buffer` with the agent's gamma for `buffer.n_step` > 1."""
    her = cfg.her if uses_her(cfg, env) else None
    if cfg.buffer.n_step == 1:
        return make_her_buffer(plan, obs_example, action_size, batch_size, her=her, env=env)
    gamma = getattr(cfg.agent, "gamma", None)
    if gamma is None:
        raise ConfigError(f"buffer.n_step={cfg.buffer.n_step} needs the agent's discount, but the config of "
                          f"algo={cfg.algo!r} has no gamma; use --buffer.n-step 1")
    return make_nstep_buffer(plan, obs_example, action_size, batch_size, cfg.buffer.n_step, gamma, her=her, env=env)


__all__ = ["ReplayBuffer", "make_her_buffer", "make_nstep_buffer", "make_replay", "uses_her", "to_batch"]
