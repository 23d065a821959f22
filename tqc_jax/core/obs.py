"""Network inputs from env observations."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def flat_obs(obs) -> jax.Array:
    """The policy/critic input: the array itself, or [observation, desired_goal] for goal envs."""
    if isinstance(obs, dict):
        return jnp.concatenate([obs["observation"], obs["desired_goal"]], axis=-1)
    return obs


def flat_size(obs_example) -> int:
    return int(jax.eval_shape(flat_obs, obs_example).shape[-1])
