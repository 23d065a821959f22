"""Hindsight experience replay as index arithmetic on the replay buffer, applied at sampling time.

For a sampled entry (absolute step t, env e), `buffer.episode_bounds` gives the first and last stored
step [start, end] of *its own* episode (same env, never across a boundary, exact after wrap-around).
The replacement goal is the achieved goal after step t' (`next_obs["achieved_goal"][t']`):

* future:  t' ~ U{t, ..., end}   (a goal reached later in the same episode, or the next state's)
* final:   t' = end
* episode: t' ~ U{start, ..., end}

Exactly `round(n * k / (k + 1))` entries of a batch of n are relabeled (the first ones; entries are
i.i.d. uniform draws, so which ones does not matter). Rewards and terminations of relabeled entries are
recomputed with the env's own pure `compute_reward` / `compute_terminated`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tqc_jax.data import buffer as rb
from tqc_jax.config import HerConfig


def n_relabeled(batch_size: int, cfg: HerConfig) -> int:
    return int(round(batch_size * cfg.relabel_fraction))


def goal_steps(state: rb.BufferState, t: jax.Array, e: jax.Array, key: jax.Array, strategy: str) -> jax.Array:
    """Absolute step t' whose next achieved goal becomes the new desired goal, per entry."""
    start, end = rb.episode_bounds(state, t, e)
    u = jax.random.uniform(key, t.shape)
    if strategy == "future":
        lo = t
    elif strategy == "episode":
        lo = start
    elif strategy == "final":
        return end
    else:
        raise ValueError(f"unknown HER strategy {strategy!r}; valid: future, final, episode")
    span = end - lo + 1
    return jnp.minimum(lo + jnp.floor(u * span).astype(jnp.int32), end)


def hindsight_goals(state: rb.BufferState, data: dict, t: jax.Array, e: jax.Array, key: jax.Array, cfg: HerConfig):
    """(goal, mask) for a batch of entries sampled at steps t of envs e (`data` as from `buffer.gather`): the
    first k/(k+1) of them (`mask`) get a hindsight goal (`goal_steps`), the others keep their own desired goal.
    None for the goal when nothing is relabelled (k = 0)."""
    n = t.shape[0]
    m = n_relabeled(n, cfg)
    mask = jnp.arange(n) < m
    if m == 0:
        return None, mask
    tg = goal_steps(state, t, e, key, cfg.strategy)
    new_goal = state.data["next_obs"]["achieved_goal"][tg % state.rows, e]
    return jnp.where(mask[:, None], new_goal, data["obs"]["desired_goal"]), mask


def relabel(state: rb.BufferState, data: dict, t: jax.Array, e: jax.Array, key: jax.Array, cfg: HerConfig, env):
    """Returns `data` (as from `buffer.gather`) with the first k/(k+1) of entries given hindsight goals.

    Also returns the boolean mask of relabeled entries."""
    goal, mask = hindsight_goals(state, data, t, e, key, cfg)
    if goal is None:
        return data, mask
    next_ag = data["next_obs"]["achieved_goal"]
    reward = jnp.where(mask, env.compute_reward(next_ag, goal).astype(jnp.float32), data["reward"])
    terminated = jnp.where(mask, env.compute_terminated(next_ag, goal).astype(jnp.float32), data["terminated"])
    obs = dict(data["obs"], desired_goal=goal)
    next_obs = dict(data["next_obs"], desired_goal=jnp.where(mask[:, None], goal, data["next_obs"]["desired_goal"]))
    return dict(data, obs=obs, next_obs=next_obs, reward=reward, terminated=terminated), mask
