"""n-step returns as index arithmetic on the replay buffer, computed at sampling time from the stored steps.

For a sampled entry (absolute step t, env e), `buffer.episode_bounds` gives the last stored step `end` of its
own episode (the newest step for one still running). The window is the steps t, t + 1, ..., t + n - 1 that
are <= end, cut after its first terminated step; with k the number of steps it keeps:

    reward     = r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}
    terminated = terminated_{t+k-1}      (1: the target does not bootstrap)
    next_obs   = next_obs_{t+k-1}        (the true final observation at an episode's end: it survives reset)
    discount   = gamma^k

so the critic target is reward + discount (1 - terminated) Q(next_obs, .). A truncated episode (time limit)
ends the window without a termination: the target bootstraps from its true final observation. A window never
crosses into the next episode of the env, nor past the newest stored step.

With a hindsight goal g (HER, `her.hindsight_goals`), every step's reward and termination are recomputed for g
by the env's own pure `compute_reward` / `compute_terminated` (so a relabelled window also stops where g is
reached, for an env that terminates on success), and obs and next_obs carry g as their desired goal.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from tqc_jax.data import buffer as rb


def window(state: rb.BufferState, t: jax.Array, e: jax.Array, n: int):
    """(steps, valid), both (N, n): the absolute steps t .. t + n - 1 of each entry's window, clipped to its
    episode's last stored step, and whether each is in the episode (<= that step)."""
    _, end = rb.episode_bounds(state, t, e)
    steps = t[:, None] + jnp.arange(n, dtype=t.dtype)[None, :]
    return jnp.minimum(steps, end[:, None]), steps <= end[:, None]


def window_rewards(state: rb.BufferState, steps: jax.Array, e: jax.Array, goal: Optional[jax.Array],
                   mask: Optional[jax.Array], env):
    """(reward, terminated), both (N, n) float32, of the window's steps: as stored, or, for the entries of
    `mask`, recomputed for their hindsight `goal` (N, G) from the goal achieved after each step."""
    rows, envs = steps % state.rows, e[:, None]
    reward = state.data["reward"][rows, envs]
    terminated = state.data["terminated"][rows, envs]
    if goal is None:
        return reward, terminated
    achieved = state.data["next_obs"]["achieved_goal"][rows, envs]  # (N, n, G)
    n, w = steps.shape
    flat_achieved = achieved.reshape((n * w,) + achieved.shape[2:])
    flat_goal = jnp.repeat(goal, w, axis=0)  # entry i's goal for each of its w steps
    new_reward = env.compute_reward(flat_achieved, flat_goal).astype(jnp.float32).reshape(n, w)
    new_term = env.compute_terminated(flat_achieved, flat_goal).astype(jnp.float32).reshape(n, w)
    return (jnp.where(mask[:, None], new_reward, reward), jnp.where(mask[:, None], new_term, terminated))


def fold(reward: jax.Array, terminated: jax.Array, valid: jax.Array, gamma: float):
    """(return, terminated, k), each (N,), of windows of per-step `reward`, `terminated` and `valid` (N, n):
    the discounted sum over the steps the window keeps (valid ones, up to and including its first
    termination), whether it ends in a termination, and how many steps it keeps (>= 1: step t is valid)."""
    ended = (terminated > 0) & valid
    ended_before = (jnp.cumsum(ended, axis=1) - ended) > 0  # a termination at an earlier step of the window
    kept = valid & ~ended_before
    powers = jnp.asarray(gamma, jnp.float32) ** jnp.arange(reward.shape[1], dtype=jnp.float32)
    ret = jnp.sum(jnp.where(kept, powers * reward, 0.0), axis=1)
    return ret, jnp.any(kept & ended, axis=1).astype(jnp.float32), jnp.sum(kept, axis=1).astype(jnp.int32)


def nstep_transitions(state: rb.BufferState, data: dict, t: jax.Array, e: jax.Array, n: int, gamma: float,
                      goal: Optional[jax.Array] = None, mask: Optional[jax.Array] = None, env=None) -> dict:
    """`data` (the entries at steps t of envs e, as from `buffer.gather`) as n-step transitions (see the module
    docstring): obs and action of step t, the n-step reward, the termination and true next observation of the
    window's last step, and `discount` = gamma^k. With `goal` and `mask` (HER) the relabelled entries' rewards,
    terminations and desired goals are those of their goal."""
    steps, valid = window(state, t, e, n)
    reward, terminated = window_rewards(state, steps, e, goal, mask, env)
    ret, term, k = fold(reward, terminated, valid, gamma)
    last = t + k - 1
    next_obs = rb.gather(state, last, e, fields=("next_obs",))["next_obs"]
    obs = data["obs"]
    if goal is not None:
        obs = dict(obs, desired_goal=goal)
        next_obs = dict(next_obs, desired_goal=jnp.where(mask[:, None], goal, next_obs["desired_goal"]))
    discount = jnp.asarray(gamma, jnp.float32) ** k.astype(jnp.float32)
    return {"obs": obs, "action": data["action"], "reward": ret, "terminated": term, "next_obs": next_obs,
            "discount": discount}


__all__ = ["window", "window_rewards", "fold", "nstep_transitions"]
