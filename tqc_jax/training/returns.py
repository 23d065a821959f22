"""Discounted Monte-Carlo returns of the training episodes' own state-action pairs, tracked on device as the
envs step: what an agent that asks for them (`tqc_jax.agents.protocol.ReturnRequest`; TQC's adaptive d) compares
its critics with. Pure functions over a `ReturnTracker` of fixed shape, stepped once per vector step by the loop
(`tqc_jax.training.loop.Loop.learn`), so nothing goes to the host.

Each env has K slots, each tracking one pair (s_t, a_t) of its current episode and the discounted sum of the
rewards since: G = r_t + gamma r_t+1 + ... + gamma^(k-1) r_t+k-1 after k rewards, with gamma^k kept beside it.
Slot j starts its pairs at the episode steps t = (j + m K) S, m = 0, 1, ..., the stride S = ceil(H / K) for the
horizon H: one pair starts every S steps, and the K slots are never both needed at once (a pair lasts at most
H <= K S steps). A pair finishes at the first of

* a termination: its G is the whole return (nothing after the terminal state), tail discount 0;
* a time limit (truncation): the tail is still owed, so the pair carries the true final observation s_T and
  its tail discount gamma^k, and the agent adds gamma^k V(s_T) from its critics;
* its horizon, k = H rewards: the same bootstrap at s_t+H, with tail discount gamma^H.

Why a horizon: an episode of 1000 steps on 1024 envs for 1M env steps never ends by its time limit (976 steps
per env), so whole-episode returns (Dorka et al.'s choice, with one env) would arrive only from terminations.
With H = 300 and gamma = 0.99 the bootstrapped tail weighs gamma^H = 0.049: if the critics are off by b
everywhere, the measured gap is b (1 - gamma^k) >= 0.95 b (at the horizon), the same sign and nearly the size;
a horizon at least the episode length gives whole episodes. Why K pairs: the pairs of one episode are
correlated, but K of them cost K rows of bookkeeping per env, where one pair per episode would give a gap
estimate from E pairs every H steps; with K the estimate comes every S steps.

Terminations and truncations stay apart: only a termination zeroes the tail. A transition at episode step 0
(`episode_length` 1) drops what the env's slots held from an earlier episode (all finished at its end unless the
episode was cut without an end: the host-env path's resume).

Shapes: E envs (this shard's), K slots, D flat observation size, A action size.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


class ReturnTracker(struct.PyTreeNode):
    """The pairs in flight: per env and slot, (E, K, ...)."""

    obs: jax.Array  # (E, K, D) the pair's flat raw observation s_t
    action: jax.Array  # (E, K, A) its action a_t
    ret: jax.Array  # (E, K) float32: the discounted sum of the rewards since, r_t + gamma r_t+1 + ...
    discount: jax.Array  # (E, K) float32: gamma^k, k the rewards summed so far
    age: jax.Array  # (E, K) int32: k
    active: jax.Array  # (E, K) bool: the slot holds a pair in flight


class FinishedPairs(NamedTuple):
    """The pairs that finished at one vector step (those of `weight` 1; the other entries are meaningless)."""

    obs: jax.Array  # (E, K, D)
    action: jax.Array  # (E, K, A)
    ret: jax.Array  # (E, K) the discounted reward sum of the pair
    tail_obs: jax.Array  # (E, D) the observation the tail is bootstrapped from (the true final one at a time limit)
    tail_discount: jax.Array  # (E, K) gamma^k where the tail is owed (a time limit, the horizon), 0 at a termination
    weight: jax.Array  # (E, K) float32: 1 where a pair finished at this step, else 0


def stride(horizon: int, pairs: int) -> int:
    """S = ceil(H / K): the episode steps between two pair starts."""
    return math.ceil(horizon / pairs)


def init(num_envs: int, pairs: int, obs_size: int, action_size: int) -> ReturnTracker:
    """No pairs in flight."""
    e, k = num_envs, pairs
    return ReturnTracker(obs=jnp.zeros((e, k, obs_size), jnp.float32), action=jnp.zeros((e, k, action_size), jnp.float32),
                         ret=jnp.zeros((e, k), jnp.float32), discount=jnp.ones((e, k), jnp.float32),
                         age=jnp.zeros((e, k), jnp.int32), active=jnp.zeros((e, k), bool))


def observe(tr: ReturnTracker, obs, action, reward, terminated, truncated, next_obs, episode_length, gamma,
            horizon: int) -> tuple[ReturnTracker, FinishedPairs]:
    """One vector step: the transition (obs (E, D) flat, action, reward, terminated, truncated, next_obs (E, D) the
    true successor) taken at episode step `episode_length` - 1 (E,) of each env. Starts a pair where that step is a
    multiple of the stride, adds the reward to every pair in flight, and returns the tracker and the pairs that
    finished (see the module docstring). `gamma` may be traced; `horizon` is H."""
    e, k = tr.ret.shape
    t = jnp.asarray(episode_length, jnp.int32) - 1  # this transition's step in its episode
    s = stride(horizon, k)
    fresh = (t == 0)[:, None]
    starts = ((t % s == 0)[:, None]) & (jnp.arange(k)[None, :] == ((t // s) % k)[:, None])  # (E, K)
    active = (tr.active & ~fresh) | starts
    keep = lambda new, old: jnp.where(starts.reshape(starts.shape + (1,) * (old.ndim - 2)), new, old)  # noqa: E731
    pair_obs = keep(jnp.broadcast_to(obs[:, None, :], tr.obs.shape), tr.obs)
    pair_action = keep(jnp.broadcast_to(action[:, None, :], tr.action.shape), tr.action)
    ret0, disc0, age0 = keep(0.0, tr.ret), keep(1.0, tr.discount), keep(0, tr.age)
    ret = ret0 + disc0 * reward[:, None]
    discount, age = disc0 * gamma, age0 + 1
    done = ((terminated > 0) | (truncated > 0))[:, None]
    finished = active & (done | (age >= horizon))
    tail = jnp.where((terminated > 0)[:, None], 0.0, discount)
    out = FinishedPairs(obs=pair_obs, action=pair_action, ret=ret, tail_obs=next_obs, tail_discount=tail,
                        weight=finished.astype(jnp.float32))
    active = active & ~finished
    return ReturnTracker(obs=pair_obs, action=pair_action, ret=jnp.where(active, ret, 0.0),
                         discount=jnp.where(active, discount, 1.0), age=jnp.where(active, age, 0), active=active), out
