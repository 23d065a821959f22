"""A replay ring buffer as pure functions over a state pytree, laid out `[time, num_envs, ...]`.

* `init` allocates `capacity // num_envs` rows of `num_envs` transitions each; `add` writes one vector
  step into row `insert_count % rows` with a dynamic-update-slice (O(num_envs); under a donated
  `lax.scan` XLA does it in place; the buffer is never rolled).
* Every entry keeps obs, action, reward, terminated, truncated and the *true* next observation
  (the pre-reset one at an episode end).
* Episode bookkeeping for HER, per env: each entry stores its episode id and the absolute insert
  index where that episode began; a ring table indexed by `episode_id % rows` holds the absolute
  index of each finished episode's last step. Episodes whose entries are still alive never share a
  slot (each alive episode owns at least one of the `rows` alive entries, and ids are consecutive),
  so the table is exact also after the buffer wraps. See `episode_bounds`.
* `plan` computes the bytes before anything is allocated; `init` refuses a buffer that does not fit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tqc_platform.errors import InputValueError


class BufferTooLargeError(InputValueError):
    """The requested buffer would not fit in the device's free memory."""


class BufferState(struct.PyTreeNode):
    data: Any  # dict of [rows, num_envs, ...] arrays: obs, action, reward, terminated, truncated, next_obs
    episode_id: jax.Array  # [rows, num_envs] int32
    episode_start: jax.Array  # [rows, num_envs] int32, absolute insert index of the episode's first step
    episode_end: jax.Array  # [rows, num_envs] int32 ring table, indexed by episode_id % rows
    current_episode: jax.Array  # [num_envs] int32
    current_start: jax.Array  # [num_envs] int32
    insert_count: jax.Array  # () int32, vector steps inserted so far

    @property
    def rows(self) -> int:
        return int(self.episode_id.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.episode_id.shape[1])


FIELDS = ("obs", "action", "reward", "terminated", "truncated", "next_obs")
_BOOKKEEPING_BYTES = 3 * 4  # episode_id, episode_start, episode_end per entry


@dataclass(frozen=True)
class BufferPlan:
    rows: int
    num_envs: int
    bytes_per_transition: int
    total_bytes: int

    @property
    def capacity(self) -> int:
        return self.rows * self.num_envs

    def describe(self) -> str:
        return (
            f"replay buffer: {self.capacity:,} transitions ({self.rows:,} steps x {self.num_envs} envs), "
            f"{self.bytes_per_transition} B each, {format_bytes(self.total_bytes)} in all"
        )


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def _example_tree(obs_example, action_size: int):
    obs = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x)), obs_example)
    f32 = jax.ShapeDtypeStruct((), jnp.float32)
    return {
        "obs": obs,
        "action": jax.ShapeDtypeStruct((action_size,), jnp.float32),
        "reward": f32,
        "terminated": f32,
        "truncated": f32,
        "next_obs": obs,
    }


def plan(capacity: int, num_envs: int, obs_example, action_size: int) -> BufferPlan:
    """Sizes the buffer for un-batched `obs_example` (an array or a dict of arrays) without allocating."""
    if capacity < num_envs:
        raise BufferTooLargeError(  # a too-small buffer is a configuration error of the same field
            f"buffer capacity {capacity} is smaller than num_envs={num_envs}: it must hold at least one step of every env"
        )
    rows = capacity // num_envs
    tree = _example_tree(obs_example, action_size)
    per = sum(int(np.prod(x.shape)) * jnp.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(tree))
    per += _BOOKKEEPING_BYTES
    return BufferPlan(rows=rows, num_envs=num_envs, bytes_per_transition=per, total_bytes=per * rows * num_envs)


def free_device_memory(device=None) -> tuple[int | None, str]:
    """Bytes free on `device` (default: the first device) and a description of where it came from."""
    device = device or jax.devices()[0]
    stats = None
    try:
        stats = device.memory_stats()
    except Exception:  # CPU devices may not implement it
        stats = None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0)), f"{device.device_kind} memory pool"
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "host RAM (MemAvailable)"
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "host RAM"
    except (ValueError, OSError, AttributeError):
        return None, "unknown"


def largest_capacity(p: BufferPlan, max_fraction: float = 0.5, device=None) -> tuple[int | None, str]:
    """The largest capacity (a whole number of vector steps of `p.num_envs`) whose buffer fits in
    `max_fraction` of the free memory of `device`, and where that memory figure came from (None if unknown)."""
    free, where = free_device_memory(device)
    if free is None:
        return None, where
    allowed = int(free * max_fraction)
    return (allowed // p.bytes_per_transition) // p.num_envs * p.num_envs, where


def check_fits(p: BufferPlan, max_fraction: float = 0.5, device=None) -> None:
    free, where = free_device_memory(device)
    if free is None:
        return
    allowed = int(free * max_fraction)
    if p.total_bytes > allowed:
        max_cap, _ = largest_capacity(p, max_fraction, device)
        raise BufferTooLargeError(
            f"buffer.capacity={p.capacity:,} needs {format_bytes(p.total_bytes)} "
            f"({p.bytes_per_transition} B per transition) but only {format_bytes(allowed)} may be used "
            f"({max_fraction:.0%} of {format_bytes(free)} free in {where}); "
            f"use --buffer.capacity {max_cap:,} or less, or raise --buffer.max-memory-fraction"
        )


def init(p: BufferPlan, obs_example, action_size: int) -> BufferState:
    tree = _example_tree(obs_example, action_size)
    data = jax.tree_util.tree_map(lambda x: jnp.zeros((p.rows, p.num_envs) + x.shape, x.dtype), tree)
    return BufferState(
        data=data,
        episode_id=jnp.zeros((p.rows, p.num_envs), jnp.int32),
        episode_start=jnp.zeros((p.rows, p.num_envs), jnp.int32),
        episode_end=jnp.full((p.rows, p.num_envs), -1, jnp.int32),
        current_episode=jnp.zeros((p.num_envs,), jnp.int32),
        current_start=jnp.zeros((p.num_envs,), jnp.int32),
        insert_count=jnp.zeros((), jnp.int32),
    )


def add(state: BufferState, transition: dict, done: jax.Array) -> BufferState:
    """Writes one vector step (every leaf `[num_envs, ...]`) at the ring index. `done` = terminated | truncated."""
    rows = state.rows
    t = state.insert_count
    row = t % rows

    def write(buf, x):
        x = jnp.asarray(x, buf.dtype)
        if x.shape != buf.shape[1:]:
            raise ValueError(f"buffer.add: got a leaf of shape {x.shape}, the buffer stores {buf.shape[1:]}")
        return jax.lax.dynamic_update_index_in_dim(buf, x, row, axis=0)

    data = jax.tree_util.tree_map(write, state.data, {k: transition[k] for k in FIELDS})
    envs = jnp.arange(state.num_envs)
    done = done > 0
    slot = state.current_episode % rows
    episode_end = state.episode_end.at[slot, envs].set(jnp.where(done, t, state.episode_end[slot, envs]))
    return state.replace(
        data=data,
        episode_id=jax.lax.dynamic_update_index_in_dim(state.episode_id, state.current_episode, row, axis=0),
        episode_start=jax.lax.dynamic_update_index_in_dim(state.episode_start, state.current_start, row, axis=0),
        episode_end=episode_end,
        current_episode=state.current_episode + done.astype(jnp.int32),
        current_start=jnp.where(done, t + 1, state.current_start),
        insert_count=t + 1,
    )


def end_open_episodes(state: BufferState) -> BufferState:
    """Ends every env's open episode at its newest stored entry, as `add` does for an entry with done = 1
    (the entries themselves, their terminated/truncated flags included, are unchanged). For a run that cannot
    continue those episodes, e.g. a resumed host-env run whose simulators start anew: HER then never draws
    a goal from across the restart. Envs whose open episode has no stored entry yet are left as they are."""
    t_last = state.insert_count - 1
    has_entries = state.current_start <= t_last
    envs = jnp.arange(state.num_envs)
    slot = state.current_episode % state.rows
    episode_end = state.episode_end.at[slot, envs].set(jnp.where(has_entries, t_last, state.episode_end[slot, envs]))
    return state.replace(
        episode_end=episode_end,
        current_episode=state.current_episode + has_entries.astype(jnp.int32),
        current_start=jnp.where(has_entries, state.insert_count, state.current_start),
    )


def size(state: BufferState) -> jax.Array:
    """Valid steps per env (rows filled)."""
    return jnp.minimum(state.insert_count, state.rows)


def oldest(state: BufferState) -> jax.Array:
    """Absolute insert index of the oldest step still stored."""
    return state.insert_count - size(state)


def sample_indices(state: BufferState, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Uniform over all valid (step, env) entries: absolute step index t (n,) and env index e (n,)."""
    k_t, k_e = jax.random.split(key)
    t = oldest(state) + jax.random.randint(k_t, (n,), 0, jnp.maximum(size(state), 1))
    e = jax.random.randint(k_e, (n,), 0, state.num_envs)
    return t, e


def finished_counts(state: BufferState) -> jax.Array:
    """(num_envs,) stored entries of each env that belong to finished episodes: every entry of env e before
    the start of its open episode, [oldest, current_start[e]) (none when that episode began before the oldest
    stored step)."""
    return jnp.clip(state.current_start - oldest(state), 0, size(state))


def sample_finished_indices(state: BufferState, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Uniform over the stored entries of finished episodes only (SB3's HER buffer rule): (t, e) as
    `sample_indices`. A flat index j ~ U{0, ..., total - 1} over those entries, env by env, is mapped to its env
    through the running counts. Falls back to `sample_indices` while no episode has finished."""
    counts = finished_counts(state)
    ends = jnp.cumsum(counts)
    total = ends[-1]
    k_j, k_any = jax.random.split(key)
    j = jax.random.randint(k_j, (n,), 0, jnp.maximum(total, 1))
    e = jnp.searchsorted(ends, j, side="right").astype(jnp.int32)
    e = jnp.minimum(e, state.num_envs - 1)
    t = oldest(state) + (j - (ends[e] - counts[e]))
    t_any, e_any = sample_indices(state, k_any, n)
    some = total > 0
    return jnp.where(some, t, t_any), jnp.where(some, e, e_any)


def gather(state: BufferState, t: jax.Array, e: jax.Array, fields=FIELDS) -> dict:
    row = t % state.rows
    return {k: jax.tree_util.tree_map(lambda x: x[row, e], state.data[k]) for k in fields}


def sample(state: BufferState, key: jax.Array, n: int) -> tuple[dict, jax.Array, jax.Array]:
    t, e = sample_indices(state, key, n)
    return gather(state, t, e), t, e


def episode_bounds(state: BufferState, t: jax.Array, e: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For stored entries at absolute steps t of envs e: the first and last absolute step of the same
    episode that are still in the buffer (the end of an unfinished episode is the newest step)."""
    row = t % state.rows
    ep = state.episode_id[row, e]
    is_open = ep == state.current_episode[e]
    end = jnp.where(is_open, state.insert_count - 1, state.episode_end[ep % state.rows, e])
    start = jnp.maximum(state.episode_start[row, e], oldest(state))
    return start, end
