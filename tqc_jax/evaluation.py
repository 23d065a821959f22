"""Deterministic evaluation: one episode per env, all envs in parallel, inside one jitted `lax.scan`."""

from __future__ import annotations

from typing import Callable, Dict

import jax
import jax.numpy as jnp

from envs import TimeLimit
from tqc_jax.obs import flat_obs


def rollout_episodes(env: TimeLimit, act: Callable[[jax.Array], jax.Array], key: jax.Array, n: int) -> Dict[str, jax.Array]:
    """Runs `n` episodes of `env` (time-limited) with `act(flat_obs) -> action`.

    Returns per-episode `return`, `length` and `success` (is_success at the episode's last step; zeros for
    envs that report none). Steps after an episode's end are masked out."""
    state = jax.vmap(env.reset)(jax.random.split(key, n))
    zeros = jnp.zeros((n,), jnp.float32)

    def body(c, _):
        s, alive, ret, length, success = c
        s = jax.vmap(env.step)(s, act(flat_obs(s.obs)))
        done = jnp.maximum(s.terminated, s.truncated)
        ret = ret + alive * s.reward
        length = length + alive
        success = jnp.where((alive > 0) & (done > 0), s.info.get("is_success", zeros), success)
        return (s, alive * (1.0 - done), ret, length, success), None

    (_, _, ret, length, success), _ = jax.lax.scan(body, (state, zeros + 1.0, zeros, zeros, zeros), None,
                                                    length=env.episode_length)
    return {"return": ret, "length": length, "success": success}
