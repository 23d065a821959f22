"""Time limit and the batched auto-reset env used by the training loop.

`TimeLimit` counts steps and sets `truncated` when the episode reaches its length; it never touches
`terminated`. `VectorEnv` vmaps an env over `num_envs` copies and resets the finished ones. Unlike
Brax's `AutoResetWrapper` it returns the *true* next observation of every transition (the pre-reset
one at an episode end) next to the observation the policy acts on next, and every reset draws a fresh
initial state and goal from the carried key.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs.core import Env, State, Wrapper


class TimeLimit(Wrapper):
    """Truncates episodes after `episode_length` steps (default: the env's own) and tracks the return."""

    def __init__(self, env: Env, episode_length: int | None = None):
        super().__init__(env)
        length = env.episode_length if episode_length is None else episode_length
        if not isinstance(length, int) or isinstance(length, bool) or length <= 0:
            raise ValueError(f"episode_length must be a positive int, got {length!r}")
        self._length = length

    @property
    def episode_length(self) -> int:  # type: ignore[override]
        return self._length

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        info = dict(state.info, steps=jnp.zeros((), jnp.int32), episode_return=jnp.zeros((), jnp.float32))
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        inner = state.replace(info={k: v for k, v in state.info.items() if k not in ("steps", "episode_return")})
        nxt = self.env.step(inner, action)
        steps = state.info["steps"] + 1
        truncated = (steps >= self._length).astype(jnp.float32)
        info = dict(nxt.info, steps=steps, episode_return=state.info["episode_return"] + nxt.reward)
        return nxt.replace(truncated=truncated, info=info)


@struct.dataclass
class VecState:
    """Batched env state (leading axis num_envs) plus the one key that draws resets."""

    env: State
    key: jax.Array


@struct.dataclass
class Transition:
    """What one vector step produced, per env. `next_obs` is the true successor (pre-reset)."""

    obs: Any
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    next_obs: Any
    # Episode bookkeeping for logging, valid where `done`.
    done: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    is_success: jax.Array


class VectorEnv:
    """`num_envs` copies of a time-limited env, auto-reset, stepped as one batch."""

    def __init__(self, env: Env, num_envs: int, episode_length: int | None = None):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs <= 0:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self.env = env if isinstance(env, TimeLimit) and episode_length is None else TimeLimit(env, episode_length)
        self.num_envs = num_envs

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def episode_length(self) -> int:
        return self.env.episode_length

    def reset_keys(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(the next carried key, one reset key per env (num_envs, 2)) drawn from a carried key."""
        key, k_reset = jax.random.split(key)
        return key, jax.random.split(k_reset, self.num_envs)

    def reset(self, key: jax.Array) -> VecState:
        key, keys = self.reset_keys(key)
        return VecState(env=jax.vmap(self.env.reset)(keys), key=key)

    def step(self, vstate: VecState, action: jax.Array, axis_names: Sequence[str] = ()) -> tuple[VecState, Transition]:
        """One batched step of every env; the finished ones are reset (see `reset_where` for `axis_names`)."""
        nxt = jax.vmap(self.env.step)(vstate.env, action)
        key, keys = self.reset_keys(vstate.key)
        done = self.done(nxt)
        after = self.reset_where(self.any_done(done, axis_names), done, keys, nxt)
        return VecState(env=after, key=key), self.transition(vstate.env, action, nxt)

    @staticmethod
    def done(nxt: State) -> jax.Array:
        """(num_envs,) bool: the episode ended (terminated or truncated) at this step."""
        return jnp.maximum(nxt.terminated, nxt.truncated) > 0

    @staticmethod
    def any_done(done: jax.Array, axis_names: Sequence[str] = ()) -> jax.Array:
        """Whether any env is done, reduced over the vmap axes `axis_names` too (see `reset_where`)."""
        pred = jnp.any(done)
        for name in axis_names:
            pred = jax.lax.psum(pred.astype(jnp.int32), name) > 0
        return pred

    def reset_where(self, pred: jax.Array, mask: jax.Array, keys: jax.Array, states: State) -> State:
        """`states` with the rows of `mask` (num_envs,) replaced by fresh resets from `keys`; the reset is
        skipped (a real `lax.cond` branch: it costs about one physics step) when `pred` is false.

        Under `vmap` a batched predicate would turn that `cond` into a `select` computing the reset every
        step, so a vmapped caller passes a predicate reduced over the vmap axes (`any_done(done, axis_names)`
        with named axes, e.g. a seed axis): the reset then runs when any env of any of them is done, and only
        the masked rows take it."""

        def reset_rows():
            fresh = jax.vmap(self.env.reset)(keys)

            def pick(new, old):
                m = mask.reshape(mask.shape + (1,) * (old.ndim - 1))
                return jnp.where(m, new, old)

            return jax.tree_util.tree_map(pick, fresh, states)

        return jax.lax.cond(pred, reset_rows, lambda: states)

    @staticmethod
    def transition(prev: State, action: jax.Array, nxt: State) -> Transition:
        """The transitions of a step from `prev` with `action` to `nxt` (before any reset)."""
        return Transition(
            obs=prev.obs,
            action=action,
            reward=nxt.reward,
            terminated=nxt.terminated,
            truncated=nxt.truncated,
            next_obs=nxt.obs,
            done=VectorEnv.done(nxt).astype(jnp.float32),
            episode_return=nxt.info["episode_return"],
            episode_length=nxt.info["steps"],
            is_success=nxt.info.get("is_success", jnp.zeros_like(nxt.reward)),
        )
